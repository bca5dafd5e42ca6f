"""Labels stage (paper 2.2): the reference annotation carried to every frame of a session.

``python -m eegexp.labels session=train out_dir=results/tiny/labels``

Eq. (1) and (2) with the hand-eye calibration and the frames' flange poses
(:mod:`eegexp.transfer`); writes ``labels/{session}.parquet`` (:mod:`eegexp.artifacts.labels`).
"""

from __future__ import annotations

import logging
from pathlib import Path

import hydra
from omegaconf import DictConfig

from ..artifacts import annotations, calibration
from ..artifacts import capture as cap
from ..artifacts.labels import write_labels
from ..artifacts.layout import LabelsDir
from ..transfer import check_camera_sees_workspace, generate_labels
from . import CONF_PATH, run_app, run_stage

log = logging.getLogger("eegexp.labels")


def labels(cfg: DictConfig, progress: bool = True) -> Path:
    lc = cfg.labels
    T_R_K, _ = calibration.read_handeye(lc.handeye)
    check_camera_sees_workspace(T_R_K, cfg.capture.workspace.center, lc.handeye)
    reference = annotations.read_reference(lc.reference, list(cfg.eeg_cap.electrodes))
    T_R_EF_ref = cap.pose_of(cap.read_frames(lc.reference_capture_dir), reference["frame"], str(lc.reference))
    df = generate_labels(Path(lc.capture_dir), T_R_K, reference, T_R_EF_ref, lc.visible_max_distance_mm,
                         int(lc.search_radius_px), progress)
    out = LabelsDir(cfg.out_dir).labels(cfg.session)
    write_labels(out, df)
    visible = float(df["visible"].mean())
    log.info("labels of %d frames x %d electrodes (%.0f %% visible) -> %s", df["frame"].nunique(),
             len(reference["names"]), 100 * visible, out)
    if visible < lc.min_visible_fraction:
        log.warning("only %.0f %% of the labels of %s are visible (labels.min_visible_fraction = %g): labels that "
                    "miss the surface point to a wrong calibration; check %s", 100 * visible, cfg.session,
                    lc.min_visible_fraction, lc.handeye)
    return out


@hydra.main(version_base="1.3", config_path=CONF_PATH, config_name="config")
def app(cfg: DictConfig) -> None:
    run_stage("labels", labels, cfg)


def main() -> None:
    run_app("labels", app)


if __name__ == "__main__":
    main()
