"""What a fine-tuning keeps of the source, measured: the adapted run of a finished ``experiment=adapt`` made
again with each ``adapt.method.freeze`` (none, bn, backbone) and each value given on the command line, each
evaluated on the session's test split.

    .venv/bin/python scripts/adapt_ablation.py experiment=adapt target=3d [adapt.method.k=20] [adapt.method.lr=3e-4]

Writes ``adapt/{session}/{run}/ablation/{freeze}[.{tag}]/`` beside the study's own variants (the study's
are not touched) and prints a Markdown table: each variant's MAE against the test split's generated labels,
with its 95 % interval (frames resampled), and its training time.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from eegexp.artifacts.dataset import read_dataset
from eegexp.artifacts.layout import Layout, RunDir
from eegexp.artifacts.runs import read_predictions
from eegexp.config.composition import compose
from eegexp.reporting.adapt import _ci, _draws
from eegexp.reporting.splits import frame_errors

FREEZE = ("none", "bn", "backbone")


def stage(name: str, overrides: list[str]) -> float:
    t = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "eegexp", name, *overrides], text=True, capture_output=True)
    if r.returncode != 0:
        sys.exit(r.stderr.strip().splitlines()[-1])
    return time.perf_counter() - t


def main() -> None:
    overrides = sys.argv[1:]
    cfg = compose(overrides)
    L = Layout(Path(cfg.paths.root))
    (session, split), = cfg.adapt.sessions.items()
    tag = ".".join(o.split("=", 1)[1] for o in overrides if o.startswith("adapt.method.") and "freeze" not in o)
    ds = read_dataset(L.dataset(split).path)
    rows = []
    for freeze in FREEZE:
        out = L.adapt_run(session, cfg.run_name, "ablation").path / (freeze + (f".{tag}" if tag else ""))
        common = [*overrides, f"session={session}", f"out_dir={out}"]
        seconds = stage("adapt", [*common, "adapt.method.mode=adapted", f"adapt.method.freeze={freeze}"])
        stage("evaluate", [*common, f"evaluate.dataset_dir={L.dataset(split).path}", f"evaluate.split={split}",
                           "evaluate.runtimes=[torch]"])
        run = RunDir(out)
        m = json.loads(run.metrics_of(split).read_text())
        cols = ["u", "v"] if m["target"] == "2d" else ["x", "y", "z"]
        err = frame_errors(read_predictions(run.predictions_of(split), cols), ds, m["target"])[0]
        lo, hi = _ci(err[_draws(len(err), 0, 41)].mean(1))
        rows.append((freeze, float(err.mean()), lo, hi, m["unit"], seconds))
    print(f"{cfg.run_name} adapted on {session}, k = {cfg.adapt.method.k}" + (f" ({tag})" if tag else "") + ":\n")
    print("| freeze | MAE [95 % interval] | adapt wall time |\n|---|---|---|")
    for freeze, mae, lo, hi, unit, s in rows:
        print(f"| {freeze} | {mae:.2f} {unit} [{lo:.2f}, {hi:.2f}] | {s:.0f} s |")
    best = min(rows, key=lambda r: r[1])
    print(f"\nlowest: {best[0]} ({np.round(best[1], 2)} {best[4]})")


if __name__ == "__main__":
    main()
