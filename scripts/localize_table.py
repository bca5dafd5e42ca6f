"""A study's montages side by side against the simulator's truth: (a) one frame, (b) the network's views
fused, (c) the same fusion fed the generated labels (the floor the fusion and the registration allow),
(d) the network's views with the true registration (the floor the network allows); no robot pose in any.

    .venv/bin/python scripts/localize_table.py experiment=learn [session=test] [localize.run=...]

Runs ``eegexp localize`` for (b), (c), (d) into ``localize/{session}.{run}/``, ``….labels/`` and
``….truth/``, each with the overrides given; (a) is
(b)'s reference frame alone (``accuracy.json``'s ``one_frame``). Prints a Markdown table of the
per-electrode Euclidean error in the true head frame (mean, median, 95th percentile; rigid: after a rigid
alignment to the truth), the fiducials' errors and the head frame's (in M, and against the montage's
electrodes aligned to the truth), and each montage's wall time.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

from eegexp.artifacts.layout import Layout
from eegexp.config.composition import compose


def run(overrides: list[str], out: Path) -> float:
    t = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "eegexp", "localize", *overrides, f"out_dir={out}"], text=True,
                       capture_output=True)
    if r.returncode != 0:
        sys.exit(r.stderr.strip().splitlines()[-1])
    return time.perf_counter() - t


def main() -> None:
    overrides = sys.argv[1:]
    cfg = compose(overrides)
    L = Layout(Path(cfg.paths.root))
    session = Path(cfg.localize.input).name
    base = L.localize(f"{session}.{cfg.localize.run}").path
    variants = {"(b) network, fused": (base, []), "(c) labels, fused": (base.with_name(f"{base.name}.labels"),
                                                                        ["localize.source=labels"]),
                "(d) network, true registration": (base.with_name(f"{base.name}.truth"),
                                                   ["localize.registration=truth"])}
    secs = {name: run(overrides + extra, out) for name, (out, extra) in variants.items()}
    acc = {k: json.loads((out / "accuracy.json").read_text()) for k, (out, _) in variants.items()}
    rows = {"(a) one frame": acc["(b) network, fused"]["one_frame"], **{k: a["electrodes"] for k, a in acc.items()}}
    print(f"{session} of {cfg.experiment_name}, {cfg.localize.run} ({acc['(b) network, fused']['frame']} frame)\n")
    print("| montage | mean (mm) | median | p95 | rigid mean | NAS / LPA / RPA (mm) | head frame (deg / mm) "
          "| the same against the electrodes | time (s) |")
    print("|---|---|---|---|---|---|---|---|---|")

    def fid(a, key):
        return " / ".join(f"{a[key][n]:.1f}" for n in ("NAS", "LPA", "RPA")) if key in a else "-"

    def frame(a, key):
        return f"{a[key]['rotation_deg']:.2f} / {a[key]['offset_mm']:.1f}" if key in a else "-"

    for k, e in rows.items():
        a = acc.get(k, {})
        t = f"{secs[k]:.1f}" if k in secs else "-"
        print(f"| {k} | {e['mean']:.2f} | {e['median']:.2f} | {e['p95']:.2f} | {e['rigid_mean']:.2f} | "
              f"{fid(a, 'fiducials')} | {frame(a, 'head_frame')} | {fid(a, 'fiducials_to_electrodes')}, "
              f"{frame(a, 'head_frame_to_electrodes')} | {t} |")


if __name__ == "__main__":
    main()
