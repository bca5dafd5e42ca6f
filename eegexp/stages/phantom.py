"""Phantom stage: a model of the phantom and its electrodes, from the training frames.

``python -m eegexp phantom out_dir=results/E/labels/phantom``

Reads the calibration, the reference annotation and its session, builds the model
(:func:`eegexp.labels.phantom.build_phantom`: ``labels.refine.model``, ``labels.fused``,
``labels.electrodes``, ``labels.views``) and writes it with its electrodes; the registered poses also
solve the camera pose again: ``calibration_check`` in phantom.json.
"""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path

import hydra
import numpy as np
from omegaconf import DictConfig

from ..artifacts import capture as cap
from ..artifacts.annotations import fiducial_marks, fiducials_of, read_reference_json
from ..artifacts.layout import CaptureDir, PhantomDir
from ..artifacts.phantom import write_phantom
from ..core import geometry as geo
from ..labels.phantom import build_phantom
from ..labels.registration import solve_T_R_K, transform_difference
from ..labels.settings import FuseSettings, RefineSettings, ViewSettings
from . import CONF_PATH, run_app, run_stage, settings
from .inputs import label_depth_offset, transfer_inputs

log = logging.getLogger("eegexp.phantom")


def registration_settings(lc) -> RefineSettings:
    """labels.refine; registering with ``icp`` where the labels use no refinement (the model needs some)."""
    s = settings(RefineSettings, lc.refine)
    return s if s.method != "none" else dataclasses.replace(s, method="icp")


def phantom(cfg: DictConfig, progress: bool = True) -> Path:
    lc = cfg.labels
    names = list(cfg.eeg_cap.electrodes)
    T_R_K, ref, T_R_EF_ref, session = transfer_inputs(lc.handeye, lc.reference, lc.reference_capture_dir, names,
                                                      cfg.capture.workspace.center, label_depth_offset(lc))
    vs = settings(ViewSettings, lc.views)
    raw = read_reference_json(lc.reference)
    marks = [(n, fr, p) for n, views in fiducial_marks(raw, lc.reference).items() for fr, p in views] \
        if raw.get("fiducial_views") else None
    ph = build_phantom(session, T_R_K, ref, T_R_EF_ref, registration_settings(lc), settings(FuseSettings, lc.fused),
                       str(lc.electrodes), vs, float(cfg.eeg_cap.electrode_radius_mm),
                       float(cfg.eeg_cap.electrode_height_mm), int(lc.workers), progress, str(lc.reference), marks)
    model, T_EF_K_ref = ph.model, ph.T_EF_K_ref
    moved = np.linalg.norm(ph.points_M - ph.clicks_M, axis=1)
    electrodes = [{
        "name": n, "x": float(p[0]), "y": float(p[1]), "z": float(p[2]), "normal": [float(x) for x in nn],
        "click_x": float(c[0]), "click_y": float(c[1]), "click_z": float(c[2]), "moved_mm": float(m),
        "n_views": int(k), "spread_mm": None if not np.isfinite(sp) else float(sp),
        "dome_mm": None if not np.isfinite(h) else float(h), "marked_frame": int(f), "carried_by": str(cb),
    } for n, p, nn, c, m, k, sp, h, f, cb in zip(names, ph.points_M, ph.normals_M, ph.clicks_M, moved, ph.n_views,
                                                 ph.spread_mm, ph.dome_mm, ref.frames, ph.carried_by)]
    if ph.view_normals_M is not None:
        for e, nv, c in zip(electrodes, ph.view_normals_M, ph.view_min_cos):
            e["view_normal"], e["view_min_cos"] = [float(x) for x in nv], float(c)
    record = {
        "model": str(lc.refine.model), "source": str(lc.electrodes), "T_EF_K_ref": T_EF_K_ref.tolist(),
        "electrodes": electrodes, "model_points": len(model.points), "frames": ph.frames,
    }
    fid = fiducials_of(raw)
    if ph.fiducials:  # marked in many frames: each carried by its frame's registration, their median
        record["fiducials"] = [{"name": k, **dict(zip("xyz", map(float, d["point"]))), "n_views": d["n_views"],
                                "spread_mm": d["spread_mm"], "frames": d["frames"]} for k, d in ph.fiducials.items()]
    elif fid:
        record["fiducials"] = [{"name": k, **dict(zip("xyz", map(float, geo.transform_points(T_EF_K_ref, p))))}
                               for k, p in fid.items()]
    if len(ph.solved) >= 10:
        record["calibration_check"] = calibration_check(ph.solved, T_R_K, cfg, CaptureDir(lc.reference_capture_dir))
    out = PhantomDir(cfg.out_dir)
    write_phantom(out.path, model, record)
    for e in electrodes:
        log.info("%-4s moved %.2f mm from its click (%d views, spread %s mm, dome %s mm)", e["name"], e["moved_mm"],
                 e["n_views"], "-" if e["spread_mm"] is None else f"{e['spread_mm']:.2f}",
                 "-" if e["dome_mm"] is None else f"{e['dome_mm']:.2f}")
        if lc.electrodes == "views" and e["n_views"] < vs.min_views and e["dome_mm"] is None:
            lower = ("labels.views.fallback_min_cos looks for it in views less face-on" if vs.fallback_min_cos is None
                     else f"none down to labels.views.fallback_min_cos = {vs.fallback_min_cos:g} either")
            log.warning("%s: found in %d views facing the camera (cos >= labels.views.min_cos = %g; "
                        "labels.views.min_views = %d) and no dome near its click: its labels are the click's, carried "
                        "by eq. (2); a session with more frames facing it finds it (%s)", e["name"], e["n_views"],
                        vs.min_cos, vs.min_views, lower)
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
