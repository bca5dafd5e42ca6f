"""How far a study's depth camera reads from the calibration board as the colour puts it: the depth offset
over the calibration session's frames (:mod:`eegexp.calibration.depth`), after the study's calibration.

    .venv/bin/python scripts/depth_offset.py experiment=heads [seed=S]

Prints each frame whose board was found (its distance, the median of measured minus expected depth over
the board, its pixels) and the offset, the mean of the frames, with its standard error. On the simulator
also the camera's true bias (``rig.sim.camera.depth_bias_mm`` as the session was captured) and each
frame's PnP distance error against the true board pose, which is what the frames' spread is.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from eegexp.artifacts import capture as cap
from eegexp.artifacts.calibration import read_detections
from eegexp.artifacts.jsonfiles import read_json
from eegexp.artifacts.layout import Layout
from eegexp.calibration.depth import depth_offset
from eegexp.config.composition import compose
from eegexp.core import geometry as geo
from eegexp.core.data import POSE_NAMES, table_poses


def main() -> None:
    cfg = compose(sys.argv[1:])
    L = Layout(Path(cfg.paths.root))
    path = L.calibration.detections
    if not path.exists():
        sys.exit(f"{path}: no calibration yet (snakemake ... -- {L.calibration.handeye})")
    det = read_detections(path)
    det = det[det["found"] & det["reason"].isin(["", "spare"])]
    capture_dir = Path(cfg.calibration.capture_dir)
    session = cap.session_frames(capture_dir)
    cb = cfg.calibration.checkerboard
    T = table_poses(det, "K_")
    off = depth_offset(det["frame"].to_numpy(), (session.load_depth(int(f)) for f in det["frame"]), T,
                       session.camera.depth, tuple(cb.inner_corners), float(cb.square_mm))

    truth = {}
    static = cap.read_truth_static(capture_dir) if cap.session(capture_dir).truth_static.exists() else None
    if static:
        poses = cap.read_truth_poses(capture_dir).set_index("frame")
        T_EF_CB = np.asarray(static["T_EF_CB"], dtype=float)
        centre = np.array([(cb.inner_corners[0] - 1) * cb.square_mm / 2, (cb.inner_corners[1] - 1) * cb.square_mm / 2, 0])
        for f, Tk in zip(det["frame"], T):
            T_true = geo.pose_to_T(poses.loc[int(f), [f"K_{c}" for c in POSE_NAMES]].to_numpy(float))
            if static.get("target") != "checkerboard":
                T_true = T_true @ T_EF_CB
            truth[int(f)] = float(geo.transform_points(Tk, centre)[2] - geo.transform_points(T_true, centre)[2])
    print(f"{capture_dir}: the board in {len(off.frames)} frames\n")
    print("| frame | distance (mm) | depth - board (mm, median) | pixels |" + (" PnP distance error (mm) |" if truth else ""))
    print("|---|---|---|---|" + ("---|" if truth else ""))
    for f, d, m, n in zip(off.frames, off.distance_mm, off.medians_mm, off.pixels):
        print(f"| {f} | {d:.0f} | {m:+.2f} | {n} |" + (f" {truth[int(f)]:+.2f} |" if truth else ""))
    print(f"\noffset {off.offset_mm:+.2f} +- {off.stderr_mm:.2f} mm (mean of {len(off.frames)} frames, its standard error)")
    if static:
        rig = read_json(cap.session(capture_dir).rig_json)
        bias = rig.get("config", {}).get("rig", {}).get("sim", {}).get("camera", {}).get("depth_bias_mm")
        if bias is not None:
            print(f"the simulated camera's bias: {float(bias):+.2f} mm; PnP's distance error over the frames: "
                  f"{np.std(list(truth.values()), ddof=1):.2f} mm (standard deviation)")


if __name__ == "__main__":
    main()
