"""Phantom stage: a model of the phantom and its electrodes, from the training frames.

``python -m eegexp phantom out_dir=results/E/labels/phantom``

The model frame M is EF as the calibration sees it at the reference frame (where eq. (1) puts the
clicks). ``labels.refine.model``: ``reference``, the reference frame's cropped cloud; ``fused``, a
TSDF of ``labels.fused.frames`` training frames, fused at eq. (2)'s poses registered to the
reference cloud, then (``labels.fused.rounds``) registered to the fusion and fused again.
``labels.electrodes``: ``click`` keeps eq. (1)'s electrodes; ``views`` finds each one again in its
most face-on training frames (:mod:`eegexp.labels.views`) and, on a fused model, at its dome's apex. The
registered poses also solve the camera pose again: ``calibration_check`` in phantom.json.
"""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path

import hydra
import numpy as np
from omegaconf import DictConfig

from ..artifacts import capture as cap
from ..artifacts.annotations import fiducials_of, read_reference_json
from ..artifacts.layout import CaptureDir, PhantomDir
from ..artifacts.phantom import write_phantom
from ..core import geometry as geo
from ..core.errors import ArtifactError
from ..labels.registration import bounding_sphere, fuse_model, model_from_frame, register_session, solve_T_R_K, transform_difference
from ..labels.settings import FuseSettings, RefineSettings, ViewSettings
from ..labels.transfer import transfer_inputs
from ..labels.views import estimate_electrodes, select_views, snap_to_domes
from . import CONF_PATH, run_app, run_stage, settings

log = logging.getLogger("eegexp.phantom")


def registration_settings(lc) -> RefineSettings:
    """labels.refine; registering with ``icp`` where the labels use no refinement (the model needs some)."""
    s = settings(RefineSettings, lc.refine)
    return s if s.method != "none" else dataclasses.replace(s, method="icp")


def phantom(cfg: DictConfig, progress: bool = True) -> Path:
    lc = cfg.labels
    names = list(cfg.eeg_cap.electrodes)
    T_R_K, ref, T_R_EF_ref = transfer_inputs(lc.handeye, lc.reference, lc.reference_capture_dir, names,
                                             cfg.capture.workspace.center)
    session = CaptureDir(lc.reference_capture_dir)
    frames = cap.read_frames(session)
    T_EF_K_ref = geo.inv(T_R_EF_ref) @ T_R_K
    camera = cap.read_camera(session)
    el_M = geo.transform_points(T_EF_K_ref, ref["points_K"])
    n_M = ref["normals_K"] @ T_EF_K_ref[:3, :3].T
    if not np.isfinite(n_M).all():
        raise ArtifactError(f"{lc.reference}: an electrode without a surface normal; the phantom needs them all")
    s = registration_settings(lc)
    center, radius = bounding_sphere(ref["points_K"], s.crop_margin_mm)
    model = model_from_frame(cap.read_depth(session, ref["frame"]), cap.read_color(session, ref["frame"]), camera,
                             T_EF_K_ref, center, radius, float(lc.fused.model_voxel_mm))
    all_frames = frames["frame"].to_numpy()
    T_R_EF = cap.poses(frames)
    T_init = geo.inv(T_R_EF) @ T_R_K  # eq. (2): T_M_K of every training frame
    workers = int(lc.workers)
    record_frames: dict[str, list[int]] = {"fused": [], "views": []}
    solved: list[tuple[np.ndarray, np.ndarray]] = []  # (T_R_EF, T_M_K) of accepted registrations

    def data(fr):
        return lambda j: (cap.read_depth(session, int(fr[j])), cap.read_color(session, int(fr[j])))

    if lc.refine.model == "fused":
        f = settings(FuseSettings, lc.fused)
        idx = np.unique(np.linspace(0, len(all_frames) - 1, min(int(f.frames), len(all_frames))).astype(int))
        fr = all_frames[idx]
        for r in range(int(f.rounds)):
            regs = register_session(session.path, fr, T_init[idx], el_M, model, camera, s, workers, progress,
                                    desc=f"phantom: fuse, round {r + 1}")
            T = np.array([g.T_EF_K for g in regs])
            centers = geo.transform_points(geo.inv(T), np.broadcast_to(el_M, (len(T),) + el_M.shape)).mean(1)
            model = fuse_model(data(fr), T, centers, radius, camera, f)
            log.info("fused %d frames (%d registered), round %d: %d points", len(fr), sum(g.accepted for g in regs),
                     r + 1, len(model.points))
        solved += [(T_R_EF[i], g.T_EF_K) for i, g in zip(idx, regs) if g.accepted]
        record_frames["fused"] = [int(x) for x in fr]
    carried = np.array(["calibration" if f != ref["frame"] else "reference frame" for f in ref["frames"]], dtype=object)
    if "marked_K" in ref:
        # a reference that spans frames: each electrode into the model frame through its own frame's
        # registered pose, not through the calibration and the robot (their error at that pose is what
        # the registration removes from every other frame's labels)
        own = np.flatnonzero(ref["frames"] != ref["frame"])
        fr = np.unique(ref["frames"][own])
        position = {int(f): j for j, f in enumerate(all_frames)}
        idx = np.array([position[int(f)] for f in fr])
        regs = register_session(session.path, fr, T_init[idx], el_M, model, camera, s, workers, progress,
                                desc="phantom: the marked frames")
        T_of = {int(f): g.T_EF_K for f, g in zip(fr, regs) if g.accepted}
        for i in own:
            T = T_of.get(int(ref["frames"][i]))
            if T is not None:
                el_M[i] = geo.transform_points(T, ref["marked_K"][i])
                n_M[i] = T[:3, :3] @ ref["marked_normals_K"][i]
                carried[i] = "registration"
        log.info("%d of %d electrodes marked in other frames carried by their frames' registrations",
                 int(np.sum(carried == "registration")), len(own))
    est = {"points_EF": el_M, "n_views": np.zeros(len(names), int), "spread_mm": np.full(len(names), np.nan)}
    dome = np.full(len(names), np.nan)
    if lc.electrodes == "views":
        v = settings(ViewSettings, lc.views)
        idx = select_views(T_init, el_M, n_M, v)
        fr = all_frames[idx]
        regs = register_session(session.path, fr, T_init[idx], el_M, model, camera, s, workers, progress,
                                desc="phantom: views")
        ok = np.array([g.accepted for g in regs], bool)
        est = estimate_electrodes(data(fr[ok]), np.array([g.T_EF_K for g in regs])[ok], el_M, n_M, camera, radius, v)
        if v.snap and lc.refine.model == "fused":
            snapped, dome = snap_to_domes(model.points, est["points_EF"], float(cfg.eeg_cap.electrode_radius_mm),
                                          float(cfg.eeg_cap.electrode_height_mm))
            est["points_EF"] = snapped
        solved += [(T_R_EF[i], g.T_EF_K) for i, g in zip(idx, regs) if g.accepted]
        record_frames["views"] = [int(x) for x in fr]
    moved = np.linalg.norm(est["points_EF"] - el_M, axis=1)
    electrodes = [{
        "name": n, "x": float(p[0]), "y": float(p[1]), "z": float(p[2]), "normal": [float(x) for x in nn],
        "click_x": float(c[0]), "click_y": float(c[1]), "click_z": float(c[2]), "moved_mm": float(m),
        "n_views": int(k), "spread_mm": None if not np.isfinite(sp) else float(sp),
        "dome_mm": None if not np.isfinite(h) else float(h), "marked_frame": int(f), "carried_by": str(cb),
    } for n, p, nn, c, m, k, sp, h, f, cb in zip(names, est["points_EF"], n_M, el_M, moved, est["n_views"],
                                                 est["spread_mm"], dome, ref["frames"], carried)]
    record = {
        "model": str(lc.refine.model), "source": str(lc.electrodes), "T_EF_K_ref": T_EF_K_ref.tolist(),
        "electrodes": electrodes, "model_points": len(model.points), "frames": record_frames,
    }
    raw = read_reference_json(lc.reference)
    fid = fiducials_of(raw)
    if fid:
        record["fiducials"] = [{"name": k, **dict(zip("xyz", map(float, geo.transform_points(T_EF_K_ref, p))))}
                               for k, p in fid.items()]
    if len(solved) >= 10:
        record["calibration_check"] = calibration_check(solved, T_R_K, cfg, session)
    out = PhantomDir(cfg.out_dir)
    write_phantom(out.path, model, record)
    for e in electrodes:
        log.info("%-4s moved %.2f mm from its click (%d views, spread %s mm, dome %s mm)", e["name"], e["moved_mm"],
                 e["n_views"], "-" if e["spread_mm"] is None else f"{e['spread_mm']:.2f}",
                 "-" if e["dome_mm"] is None else f"{e['dome_mm']:.2f}")
    if "calibration_check" in record:
        c = record["calibration_check"]
        log.info("calibration check: T_R_K solved from %d registered poses differs from the calibration's by %.2f mm "
                 "at the workspace centre, %.3f deg%s", c["n_poses"], c["vs_calibration_mm"], c["vs_calibration_deg"],
                 f" (the calibration vs the truth: {c['calibration_vs_truth_mm']:.2f} mm, "
                 f"{c['calibration_vs_truth_deg']:.3f} deg; the solved one vs the truth: {c['solved_vs_truth_mm']:.2f} mm, "
                 f"{c['solved_vs_truth_deg']:.3f} deg)" if "solved_vs_truth_mm" in c else "")
    log.info("phantom model (%s, %d points) and its electrodes (%s) -> %s", record["model"], record["model_points"],
             record["source"], out.path)
    return out.path


def calibration_check(solved, T_R_K: np.ndarray, cfg: DictConfig, session: CaptureDir) -> dict:
    """T_R_K solved from the registered poses, against the calibration's (and the simulator's truth)."""
    B = np.array([b for b, _ in solved])
    A = np.array([a for _, a in solved])
    Y, _ = solve_T_R_K(B, A)
    at = np.asarray(cfg.capture.workspace.center, dtype=float)
    d, a = transform_difference(T_R_K, Y, at)
    out = {"n_poses": len(solved), "T_R_K": Y.tolist(), "vs_calibration_mm": d, "vs_calibration_deg": a,
           "at": "the workspace centre (capture.workspace.center)"}
    truth = cap.read_truth_static(session) if session.has_truth else None
    if truth is not None and "T_R_K" in truth:
        T_true = np.asarray(truth["T_R_K"], dtype=float)
        out["calibration_vs_truth_mm"], out["calibration_vs_truth_deg"] = transform_difference(T_true, T_R_K, at)
        out["solved_vs_truth_mm"], out["solved_vs_truth_deg"] = transform_difference(T_true, Y, at)
    return out


@hydra.main(version_base="1.3", config_path=CONF_PATH, config_name="config")
def app(cfg: DictConfig) -> None:
    run_stage("phantom", phantom, cfg)


def main() -> None:
    run_app("phantom", app)


if __name__ == "__main__":
    main()
