"""A session's frames to a subject's montage: the network on every frame, the frames registered to each
other, the views fused, in one run.

    python bench/bench_localize.py --session results/learn/capture/train \
        --model results/learn/runs/densenet121-rgbd-3d/model.pt [--frames 100] [--runtime onnxruntime]

The first ``--frames`` frames of the session. Timed: (1) the network on them under ``--runtime``
(``eegexp.localize.predictions.network_points``: the frames read, registered, cropped and batched
included), (2) ``eegexp.localize.montage.localize`` seeded by the session's generated labels
(``--labels``, default ``labels/{session}.parquet`` beside the capture folder) with 2 mm of noise per
axis, the error of a network that has learned, so that the registration's work is what a real montage
costs whatever the model given has learned (its weights do not change the inference's time). The goal:
100 frames to a montage in 30 s on 2 cores.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time
from pathlib import Path

import numpy as np
import torch
from common import RESULTS, report  # bench/common.py (the scripts run from bench/)

from eegexp.artifacts import capture as cap
from eegexp.artifacts import runs
from eegexp.artifacts.dataset import crop_box_of
from eegexp.artifacts.labels import read_parquet
from eegexp.core.data import FIDUCIALS, to_array
from eegexp.learn.inference import example_input, make_runner
from eegexp.learn.models import model_from_checkpoint
from eegexp.localize.montage import localize
from eegexp.localize.predictions import network_points
from eegexp.localize.settings import LocalizeSettings


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--session", type=Path, required=True)
    ap.add_argument("--model", type=Path, required=True)
    ap.add_argument("--labels", type=Path)
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--runtime", default="onnxruntime")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--out", type=Path, default=RESULTS / "localize.json")
    a = ap.parse_args()
    session = cap.session_frames(a.session)
    keep = slice(0, min(a.frames, len(session.frames)))
    session = dataclasses.replace(session, frames=session.frames[keep], poses=session.poses[keep])
    ck = runs.read_model(a.model)
    cpu = torch.device("cpu")
    runner = make_runner(model_from_checkpoint(ck, cpu), a.runtime, cpu, example_input(ck))
    t0 = time.perf_counter()
    network_points(runner, ck, session, crop_box_of(ck), 3, progress=False)
    t1 = time.perf_counter()
    labels = a.labels or a.session.parent.parent / "labels" / f"{a.session.name}.parquet"
    df = read_parquet(labels, ["frame", "electrode", "x", "y", "z"])
    names = [n for n in df["electrode"].unique() if n not in FIDUCIALS] + [n for n in FIDUCIALS if n in set(df["electrode"])]
    pts = to_array(df, session.frames, names, ["x", "y", "z"])
    pts += np.random.default_rng(0).normal(0, 2.0, pts.shape)
    t2 = time.perf_counter()
    m = localize(session, pts, names, LocalizeSettings(), workers=a.workers, progress=False)
    t3 = time.perf_counter()
    report({"frames": len(session.frames), "runtime": a.runtime, "input": "x".join(map(str, ck["input_size"])),
            "predict_s": round(t1 - t0, 2), "register_fuse_s": round(t3 - t2, 2), "total_s": round(t1 - t0 + t3 - t2, 2),
            "registered": int(m.poses.accepted.sum()), "frame": m.frame, "cores": os.cpu_count(),
            "torch_threads": torch.get_num_threads()}, a.out)


if __name__ == "__main__":
    main()
