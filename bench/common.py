"""What every benchmark script does with its result: a JSON file and a two-line table."""

from __future__ import annotations

import json
from pathlib import Path

# results/bench/ of the checkout, wherever a script is run from (`make bench` from the root, the README's
# `cd bench && python ...` from bench/): never a results/ folder beside the scripts
RESULTS = Path(__file__).resolve().parents[1] / "results" / "bench"


def report(rows: dict | list[dict], out: Path) -> None:
    """Write ``rows`` (one result or several with the same keys) to ``out`` and print them as TSV."""
    rows = [rows] if isinstance(rows, dict) else rows
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(rows if len(rows) > 1 else rows[0], indent=2) + "\n")
    print("\t".join(rows[0]))
    for r in rows:
        print("\t".join(str(v) for v in r.values()))
    print(f"written to {out}")
