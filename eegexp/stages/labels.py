"""Labels stage (paper 2.2): the reference annotation carried to every frame of a session.

``python -m eegexp labels session=train out_dir=results/tiny/labels``

Eq. (1) and (2) with the hand-eye calibration and the frames' flange poses
(:mod:`eegexp.labels.transfer`); writes ``labels/{session}.parquet`` (:mod:`eegexp.artifacts.labels`).
"""

from __future__ import annotations

import logging
from collections import Counter
from pathlib import Path

import hydra
import numpy as np
import pandas as pd
from omegaconf import DictConfig

from ..artifacts import capture as cap
from ..artifacts.annotations import read_reference_json
from ..artifacts.labels import write_labels
from ..artifacts.layout import LabelsDir
from ..artifacts.phantom import read_phantom, write_registration
from ..calibration.depth import with_depth_offset
from ..config import uses_phantom
from ..core import geometry as geo
from ..core.data import FIDUCIALS
from ..labels.registration import register_session
from ..labels.settings import RefineSettings
from ..labels.transfer import generate_labels, with_fiducials
from . import CONF_PATH, run_app, run_stage, settings
from .inputs import label_depth_offset, transfer_inputs

log = logging.getLogger("eegexp.labels")


def labels(cfg: DictConfig, progress: bool = True) -> Path:
    lc = cfg.labels
    names = list(cfg.eeg_cap.electrodes)
    depth_offset = label_depth_offset(lc)
    T_R_K, reference, T_R_EF_ref, ref_session = transfer_inputs(lc.handeye, lc.reference, lc.reference_capture_dir,
                                                                names, cfg.capture.workspace.center, depth_offset)
    if lc.fiducials:  # NAS, LPA, RPA: targets beside the electrodes
        reference = with_fiducials(reference, read_reference_json(lc.reference), T_R_K, ref_session, str(lc.reference))
    same = Path(lc.capture_dir).resolve() == Path(lc.reference_capture_dir).resolve()
    # frames.csv, the camera; images on demand
    session = ref_session if same else with_depth_offset(cap.session_frames(lc.capture_dir), depth_offset)
    T_R_EF = session.T_R_EF
    T_M_K = geo.inv(T_R_EF) @ T_R_K  # eq. (2) in the model frame M (EF as the calibration sees it)
    regs = None
    refined = None
    if uses_phantom(lc):
        model, ph = read_phantom(lc.phantom, names)
        if lc.refine.method != "none":
            regs = register_session(session, session.frames, T_M_K, ph["points"], model,
                                    settings(RefineSettings, lc.refine), int(lc.workers), progress,
                                    desc=f"refine {cfg.session}")
            T_M_K = np.array([g.T_EF_K for g in regs])
        refined = {"T_M_K": T_M_K, "points_M": ph["points"], "normals_M": ph["normals"]}
        if lc.fiducials:
            n = len(names)
            refined["points_M"] = np.vstack([ph["points"], phantom_fiducials(ph, reference.points_K[n:], T_R_EF_ref,
                                                                             T_R_K)])
            refined["normals_M"] = np.vstack([ph["normals"], reference.normals_K[n:]])
    df = generate_labels(session, T_R_K, reference, T_R_EF_ref, lc.visible_max_distance_mm,
                         int(lc.search_radius_px), progress, refined=refined, pixel=str(lc.pixel))
    out_dir = LabelsDir(cfg.out_dir)
    out = out_dir.labels(cfg.session)
    write_registration(out_dir.registration(cfg.session), registration_table(session.frames, T_R_EF, T_R_EF_ref, T_M_K, regs,
                                                                             str(lc.refine.method)))
    write_labels(out, df)
    visible = float(df.loc[df["electrode"].isin(names), "visible"].mean())
    log.info("labels of %d frames x %d electrodes%s (%.0f %% visible) -> %s", df["frame"].nunique(), len(names),
             " and the fiducials" if lc.fiducials else "", 100 * visible, out)
    if regs is not None:
        n_ok = sum(g.accepted for g in regs)
        why = Counter(g.reason for g in regs if not g.accepted)
        log.info("refined %d of %d frames (%s); median correction %.2f mm, %.3f deg", n_ok, len(regs),
                 ", ".join(f"{k}: {v}" for k, v in sorted(why.items())) or "none flagged",
                 float(np.median([g.correction_mm for g in regs if g.accepted] or [0.0])),
                 float(np.median([g.correction_deg for g in regs if g.accepted] or [0.0])))
    if visible < lc.min_visible_fraction:
        log.warning("only %.0f %% of the labels of %s are visible (labels.min_visible_fraction = %g): labels that "
                    "miss the surface point to a wrong calibration; check %s", 100 * visible, cfg.session,
                    lc.min_visible_fraction, lc.handeye)
    return out


def phantom_fiducials(ph: dict, fiducials_K: np.ndarray, T_R_EF_ref: np.ndarray, T_R_K: np.ndarray) -> np.ndarray:
    """NAS, LPA, RPA in the model frame M: the phantom's, where it fused them from marks in many frames;
    else the reference's (K of the reference frame) by eq. (1) at the reference pose, as the phantom's clicks."""
    fused = {f["name"]: f for f in ph.get("fiducials") or [] if f.get("n_views")}
    if set(FIDUCIALS) <= set(fused):
        return np.array([[fused[k]["x"], fused[k]["y"], fused[k]["z"]] for k in FIDUCIALS], dtype=float)
    return geo.transform_points(geo.inv(T_R_EF_ref) @ T_R_K, fiducials_K)


def registration_table(frames: np.ndarray, T_R_EF, T_R_EF_ref, T_M_K, regs, method: str) -> pd.DataFrame:
    """The registration table (labels/{session}.registration.csv) of a session's frames."""
    rot = geo.rotation_angle_deg(np.einsum("ji,fjk->fik", T_R_EF_ref[:3, :3], T_R_EF[:, :3, :3]))
    rows = {"frame": frames, "method": method}
    if regs is None:
        rows.update(accepted=False, reason="off", fitness=np.nan, coverage=np.nan, rmse_mm=np.nan, n_points=0,
                    correction_mm=0.0, correction_deg=0.0)
    else:
        rows.update(accepted=[g.accepted for g in regs], reason=[g.reason for g in regs],
                    fitness=[g.fitness for g in regs], coverage=[g.coverage for g in regs],
                    rmse_mm=[g.rmse_mm for g in regs], n_points=[g.n_points for g in regs],
                    correction_mm=[g.correction_mm for g in regs], correction_deg=[g.correction_deg for g in regs])
    rows["rotation_from_reference_deg"] = rot
    rows.update(cap.pose_table(T_M_K))
    return pd.DataFrame(rows)


@hydra.main(version_base="1.3", config_path=CONF_PATH, config_name="config")
def app(cfg: DictConfig) -> None:
    run_stage("labels", labels, cfg)


def main() -> None:
    run_app("labels", app)


if __name__ == "__main__":
    main()
