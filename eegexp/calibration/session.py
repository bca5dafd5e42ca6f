"""A calibration session end to end (paper 2.1, 3): the board in every frame, the seeded split
into solving and held-out pairs, every method solved and measured, the selection; and the depth's
offset from the boards' planes (:mod:`.depth`).

Poses: ``T_R_EF`` the session's flange poses, ``T_K_CB`` from PnP in the depth camera K; all mm. The
calibrate stage reads the session (:class:`eegexp.core.data.SessionFrames`) and the simulator's truth,
and writes what this returns.
"""

from __future__ import annotations

import logging

import numpy as np
import pandas as pd
from tqdm import tqdm

from ..core import geometry as geo
from ..core.camera import register_color_to_depth
from ..core.data import POSE_NAMES, SessionFrames, table_poses
from .board import board_corners, board_pose, detect_corners
from .depth import DepthOffset, frame_offset
from .methods import held_out_errors, solve
from .qr24 import CalibrationError
from .settings import CalibrationSettings

log = logging.getLogger("eegexp.calibrate")


def detect_session(session: SessionFrames, cal: CalibrationSettings, progress: bool = True) -> pd.DataFrame:
    """Board pose per calibration frame: a row per frame with ``found``, the reprojection RMS and
    ``T_K_CB`` as a pose (K_x..K_rz), or the reason it was dropped; then its flange pose (x..rz)."""
    camera, cb = session.camera, cal.checkerboard
    corners_CB = board_corners(tuple(cb.inner_corners), cb.square_mm)
    rows = []
    for frame, pose_EF in tqdm(zip(session.frames, session.poses), total=len(session.frames), desc="detect board",
                               unit="frame", disable=not progress):
        i = int(frame)
        depth = session.load_depth(i)
        reg = register_color_to_depth(session.load_color(i), depth, camera)
        row = {"frame": i, "found": False, "reprojection_px": np.nan, "reason": "", "depth_offset_mm": np.nan,
               "depth_pixels": 0}
        corners = detect_corners(reg, tuple(cb.inner_corners))
        if corners is None:
            row["reason"] = "board not found"
            log.info("frame %d: board not found, dropped", i)
        else:
            pose = board_pose(corners, corners_CB, camera.depth)
            row.update(found=True, reprojection_px=pose.reprojection_px)
            row["depth_offset_mm"], row["depth_pixels"] = frame_offset(depth, pose.T_K_CB, camera.depth,
                                                                       tuple(cb.inner_corners), cb.square_mm)
            row.update({f"K_{c}": v for c, v in zip(POSE_NAMES, geo.T_to_pose(pose.T_K_CB))})
            row["corners"] = corners.round(4).ravel().tolist()
            if pose.reprojection_px > cal.max_reprojection_px:
                row["reason"] = f"reprojection {pose.reprojection_px:.2f} px > {cal.max_reprojection_px}"
                log.info("frame %d: %s, dropped", i, row["reason"])
        row.update({c: float(v) for c, v in zip(POSE_NAMES, pose_EF)})
        rows.append(row)
    return pd.DataFrame(rows)


def session_depth_offset(det: pd.DataFrame, usable: np.ndarray) -> dict | None:
    """The depth's offset over the usable frames' boards (:class:`eegexp.calibration.depth.DepthOffset`) as
    handeye.json records it; None, with a warning, where no board showed enough depth pixels."""
    d = det.set_index("frame").loc[usable]
    d = d[np.isfinite(d["depth_offset_mm"].to_numpy(dtype=float))]
    if d.empty:
        log.warning("no calibration board showed enough depth pixels: the depth's offset is not measured")
        return None
    off = DepthOffset(d.index.to_numpy(), d["depth_offset_mm"].to_numpy(dtype=float), d["depth_pixels"].to_numpy())
    err = off.stderr_mm
    log.info("depth offset: the depth reads %.2f mm %s the boards' planes (standard error %s, %d frames)",
             abs(off.offset_mm), "beyond" if off.offset_mm >= 0 else "short of",
             f"{err:.2f} mm" if np.isfinite(err) else "unknown", len(off.frames))
    return {"offset_mm": off.offset_mm, "stderr_mm": err if np.isfinite(err) else None, "frames": len(off.frames)}


def split_pairs(usable: np.ndarray, n_solve: int, n_eval: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Seeded split of usable frame ids into held-out (``n_eval``) and solving (up to ``n_solve``) pairs."""
    if len(usable) < n_eval + 3:
        raise CalibrationError(
            f"only {len(usable)} usable calibration frames; {n_eval} held out plus at least 3 to solve are needed"
        )
    perm = np.random.default_rng([seed, 31]).permutation(usable)
    held_out = np.sort(perm[:n_eval])
    solving = np.sort(perm[n_eval : n_eval + n_solve])
    if len(solving) < n_solve:
        log.warning("only %d solving pairs (calibration.n_solve = %d): too few frames were usable", len(solving), n_solve)
    return solving, held_out


def _corners(df: pd.DataFrame) -> list[np.ndarray]:
    return [np.asarray(c, dtype=float).reshape(-1, 2) for c in df["corners"]]


def _stats(x: np.ndarray) -> tuple[float, float]:
    return float(np.mean(x)), float(np.std(x))


def calibrate_session(session: SessionFrames, cal: CalibrationSettings, seed: int, truth: dict | None = None,
                      progress: bool = True) -> tuple[dict, pd.DataFrame, pd.DataFrame]:
    """Calibrate from one checkerboard session. ``truth``: the simulator's ``T_R_K`` and ``T_EF_CB``
    (the report then gives each method's own error). Returns the hand-eye record (handeye.json), the
    per-method report and the per-frame detections. The settings are checked by the config's
    validation (``select`` one of ``methods`` or best)."""
    camera = session.camera
    corners_CB = board_corners(tuple(cal.checkerboard.inner_corners), cal.checkerboard.square_mm)

    det = detect_session(session, cal, progress)
    usable = det.loc[det["found"] & (det["reason"] == ""), "frame"].to_numpy()
    solving, held_out = split_pairs(usable, int(cal.n_solve), int(cal.n_eval), int(seed))
    det["use"] = np.where(det["frame"].isin(solving), "solve", np.where(det["frame"].isin(held_out), "eval", "dropped"))
    det.loc[(det["use"] == "dropped") & (det["reason"] == ""), "reason"] = "spare"
    S = det.set_index("frame").loc[solving]
    E = det.set_index("frame").loc[held_out]

    if truth is not None:
        truth = {k: np.asarray(truth[k], dtype=float) for k in ("T_R_K", "T_EF_CB")}
    results, report = {}, []
    for m in cal.methods:
        T_R_K, T_EF_CB = solve(m, table_poses(S), table_poses(S, "K_"), _corners(S), corners_CB, camera.depth)
        err = held_out_errors(T_R_K, T_EF_CB, table_poses(E), table_poses(E, "K_"), _corners(E), corners_CB, camera.depth)
        row = {"method": m, "n_solve": len(S), "n_eval": len(E)}
        row["position_mm_mean"], row["position_mm_std"] = _stats(err["position_mm"])
        row["rotation_deg_mean"], row["rotation_deg_std"] = _stats(err["rotation_deg"])
        row["corner_px_mean"], row["corner_px_std"] = _stats(err["corner_px"])
        if truth is not None:
            row["truth_T_R_K_mm"], row["truth_T_R_K_deg"] = map(float, geo.pose_distance(T_R_K, truth["T_R_K"]))
            row["truth_T_EF_CB_mm"], row["truth_T_EF_CB_deg"] = map(float, geo.pose_distance(T_EF_CB, truth["T_EF_CB"]))
        results[m] = {"T_R_K": T_R_K, "T_EF_CB": T_EF_CB, "errors": row}
        report.append(row)
        log.info("%-12s held-out position %.2f +- %.2f mm, rotation %.2f +- %.2f deg", m,
                 row["position_mm_mean"], row["position_mm_std"], row["rotation_deg_mean"], row["rotation_deg_std"])

    chosen = min(results, key=lambda k: results[k]["errors"]["position_mm_mean"]) if cal.select == "best" else cal.select
    rep = pd.DataFrame(report)
    rep["selected"] = rep["method"] == chosen
    handeye = {
        "method": chosen,
        "selected_by": "lowest held-out position error" if cal.select == "best" else "calibration.select",
        "T_R_K": results[chosen]["T_R_K"].tolist(),
        "T_EF_CB": results[chosen]["T_EF_CB"].tolist(),
        "units": "mm",
        "pairs": {
            "solve": [int(i) for i in solving],
            "eval": [int(i) for i in held_out],
            "dropped": [{"frame": int(r.frame), "reason": r.reason} for r in det.itertuples() if r.use == "dropped"],
        },
        "depth": session_depth_offset(det, usable),
        "errors": {m: results[m]["errors"] for m in results},
        "methods": {m: {"T_R_K": results[m]["T_R_K"].tolist(), "T_EF_CB": results[m]["T_EF_CB"].tolist()} for m in results},
    }
    return handeye, rep, det.drop(columns=["corners"], errors="ignore")
