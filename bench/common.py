"""What every benchmark script does with its result: a JSON file and a two-line table."""

from __future__ import annotations

import argparse
import json
import sys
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


def two_checkouts(doc: str, rounds: int, out: Path, more_args=None) -> tuple[argparse.Namespace, dict[str, tuple[Path, Path, str]]]:
    """The command line of a bench that runs this checkout's study and, with ``--other``, another
    checkout's in turns: the arguments, and per version (checkout, results root, Python). ``more_args``
    adds the bench's own options to the parser."""
    ap = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    if more_args:
        more_args(ap)
    ap.add_argument("--results", type=Path, required=True, help="the results root of this checkout's study")
    ap.add_argument("--experiment", default="tiny")
    ap.add_argument("--rounds", type=int, default=rounds)
    ap.add_argument("--other", type=Path, help="another checkout, run in turns with this one")
    ap.add_argument("--other-results", type=Path, help="the results root of the other checkout's study")
    ap.add_argument("--other-python", default=sys.executable,
                    help="the Python (its venv) the other checkout runs with; default: this one's")
    ap.add_argument("--out", type=Path, default=out)
    a = ap.parse_args()
    versions = {"this": (Path(__file__).resolve().parents[1], a.results.resolve(), sys.executable)}
    if a.other:
        if not a.other_results:
            ap.error("--other needs --other-results (each checkout runs its own study)")
        versions["other"] = (a.other.resolve(), a.other_results.resolve(), a.other_python)
    return a, versions
