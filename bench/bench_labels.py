"""Benchmark the label stage's hot path against the PNG-decode-bound limit, in one run.

    python bench/bench_labels.py [SESSION_DIR] [--repeat 3]

SESSION_DIR is a capture session of the simulator (default: results/tiny/capture/train;
made there by `snakemake` first). Decode-bound limit: frames per second of just reading the
depth PNGs. Labels: reading them and finding the nearest cloud point of every electrode
(the window search), as the stage does. Goal: labels >= 50 % of the limit.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import pandas as pd
from common import RESULTS, report  # bench/common.py (the scripts run from bench/)

from eegexp.artifacts import capture as cap
from eegexp.core.io import read_png
from eegexp.labels.transfer import nearest_points


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("session", nargs="?", default="results/tiny/capture/train", type=Path)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--out", type=Path, default=RESULTS / "labels.json")
    args = ap.parse_args()
    frames = cap.read_frames(args.session)["frame"].to_numpy()
    cam = cap.read_camera(args.session).depth
    truth = pd.read_csv(args.session / "truth" / "electrodes.csv")
    points = {f: g[["x", "y", "z"]].to_numpy() for f, g in truth.groupby("frame")}
    paths = [cap.session(args.session).depth_png(int(f)) for f in frames]
    _ = cam.pixel_rays  # cached once per run, as in the stage
    decode, label = [], []
    for _ in range(args.repeat):
        t = time.perf_counter()
        for p in paths:
            read_png(p, color=False)
        decode.append(time.perf_counter() - t)
        t = time.perf_counter()
        for f, p in zip(frames, paths):
            nearest_points(read_png(p, color=False), cam, points[f])
        label.append(time.perf_counter() - t)
    n = len(paths)
    res = {
        "frames": n, "electrodes": len(next(iter(points.values()))),
        "decode_fps": round(n / min(decode), 1), "labels_fps": round(n / min(label), 1),
    }
    res["labels_vs_decode"] = round(res["labels_fps"] / res["decode_fps"], 3)
    report(res, args.out)


if __name__ == "__main__":
    main()
