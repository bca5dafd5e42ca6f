"""The choices of a fine-tuning, measured: a run of a finished ``experiment=adapt`` adapted again for each
combination of the values of ``--vary KEY=V1,V2,...`` (by default what of the source stays,
``adapt.method.freeze``: none, bn, backbone), with the other overrides given, each evaluated on the
session's test split.

    .venv/bin/python scripts/adapt_ablation.py experiment=adapt target=3d [adapt.method.lr=3e-4] \
        [--vary adapt.method.augment=null,photometric --vary adapt.method.mode=adapted,scratch]

Writes ``adapt/{session}/{run}/ablation/{values}[.{tag}]/`` beside the study's own variants (the study's
are not touched) and prints a Markdown table: each variant's MAE against the test split's generated labels,
with its 95 % interval (frames resampled), and its training time.
"""

from __future__ import annotations

import itertools
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from eegexp.artifacts.dataset import read_dataset
from eegexp.artifacts.layout import Layout, RunDir
from eegexp.config.composition import compose
from eegexp.reporting.adapt import frame_draws
from eegexp.reporting.splits import quantile_interval
from eegexp.stages.report import run_errors

VARY = ["adapt.method.freeze=none,bn,backbone"]  # without --vary


def stage(name: str, overrides: list[str]) -> float:
    t = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "eegexp", name, *overrides], text=True, capture_output=True)
    if r.returncode != 0:
        sys.exit(r.stderr.strip().splitlines()[-1])
    return time.perf_counter() - t


def main() -> None:
    args, vary = sys.argv[1:], []
    while "--vary" in args:
        i = args.index("--vary")
        vary.append(args[i + 1])
        del args[i : i + 2]
    keys = [v.split("=", 1)[0] for v in vary or VARY]
    values = [v.split("=", 1)[1].split(",") for v in vary or VARY]
    overrides = args
    cfg = compose(overrides)
    L = Layout(Path(cfg.paths.root))
    (session, split), = cfg.adapt.sessions.items()
    tag = ".".join(o.split("=", 1)[1] for o in overrides if o.startswith("adapt.method."))
    ds = read_dataset(L.dataset(split).path)
    rows = []
    for combo in itertools.product(*values):
        name = "-".join(combo)
        out = L.adapt_run(session, cfg.run_name, "ablation").path / (name + (f".{tag}" if tag else ""))
        common = [*overrides, f"session={session}", f"out_dir={out}"]
        seconds = stage("adapt", [*common, *(f"{k}={v}" for k, v in zip(keys, combo))])
        stage("evaluate", [*common, f"evaluate.dataset_dir={L.dataset(split).path}", f"evaluate.split={split}",
                           "evaluate.runtimes=[torch]"])
        m, err, _ = run_errors(RunDir(out), split, ds)
        lo, hi = quantile_interval(err[frame_draws(len(err), 0, 41)].mean(1))
        rows.append((" | ".join(combo), float(err.mean()), lo, hi, m["unit"], seconds))
    print(f"{cfg.run_name} on {session}, k = {cfg.adapt.method.k}" + (f" ({tag})" if tag else "") + ":\n")
    print(f"| {' | '.join(keys)} | MAE [95 % interval] | adapt wall time |\n|{'---|' * (len(keys) + 2)}")
    for name, mae, lo, hi, unit, s in rows:
        print(f"| {name} | {mae:.2f} {unit} [{lo:.2f}, {hi:.2f}] | {s:.0f} s |")
    best = min(rows, key=lambda r: r[1])
    print(f"\nlowest: {best[0]} ({np.round(best[1], 2)} {best[4]})")


if __name__ == "__main__":
    main()
