"""Benchmark the label refinement in frames per second, against eq. (2) alone, in one run.

    python bench/bench_refine.py STUDY_DIR [--frames 200] [--workers 1 2]

STUDY_DIR is an experiment's results folder with a phantom model (``labels/phantom/``, made by
``snakemake --config experiment=refined`` or the phantom stage), its calibration, reference and a
captured ``capture/train`` session. For the first FRAMES training frames it times: eq. (2) with the
paper's labels (reading depth, nearest points); the registration with point-to-plane ICP only
(depth PNG, crop, ICP); and with colored ICP (the color PNG too), in 1 and 2 worker processes.
Goal: at least 20 frames/s on 2 cores.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np
from common import RESULTS, report  # bench/common.py (the scripts run from bench/)

from eegexp.artifacts import annotations, calibration
from eegexp.artifacts import capture as cap
from eegexp.artifacts.phantom import read_phantom
from eegexp.core import geometry as geo
from eegexp.labels.registration import register_session
from eegexp.labels.settings import RefineSettings
from eegexp.labels.transfer import nearest_points, transfer_labels


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("study", type=Path)
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--out", type=Path, default=RESULTS / "refine.json")
    args = ap.parse_args()
    root = args.study
    session = root / "capture" / "train"
    ref_json = root / "annotations" / "reference.json"
    names = [e["name"] for e in annotations.read_reference_json(ref_json)["electrodes"]]
    T_R_K, _ = calibration.read_handeye(root / "calibration" / "handeye.json")
    ref = annotations.read_reference(ref_json, names)
    model, ph = read_phantom(root / "labels" / "phantom", names)
    frames_df = cap.read_frames(session)
    frames = frames_df["frame"].to_numpy()[: args.frames]
    T_R_EF = cap.poses(frames_df)[: args.frames]
    T_init = geo.inv(T_R_EF) @ T_R_K
    camera = cap.read_camera(session)
    n = len(frames)
    rows = []
    # eq. (2) alone: the paper's labels of these frames (depth PNG + the nearest-point search)
    t = time.perf_counter()
    labels_K = transfer_labels(cap.pose_of(frames_df, ref["frame"], "ref"), T_R_K, ref["points_K"], T_R_EF)
    for j, f in enumerate(frames):
        nearest_points(cap.read_depth(session, int(f)), camera.depth, labels_K[j])
    base = n / (time.perf_counter() - t)
    rows.append({"what": "eq. (2) + nearest point (the paper)", "workers": 1, "frames": n, "fps": round(base, 1),
                 "accepted": "", "vs_eq2": 1.0})
    for method in ("icp", "colored"):
        s = RefineSettings(method=method)
        for w in args.workers:
            t = time.perf_counter()
            regs = register_session(cap.session_frames(session), frames, T_init, ph["points"], model, s, w,
                                    progress=False)
            fps = n / (time.perf_counter() - t)
            rows.append({"what": f"registration, {method}", "workers": w, "frames": n, "fps": round(fps, 1),
                         "accepted": sum(g.accepted for g in regs), "vs_eq2": round(fps / base, 3)})
    for r in rows:
        r["cpus"] = os.cpu_count()
    report(rows, args.out)
    print(f"median correction {np.median([g.correction_mm for g in regs if g.accepted]):.2f} mm")


if __name__ == "__main__":
    main()
