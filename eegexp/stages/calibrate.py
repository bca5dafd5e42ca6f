"""Calibrate stage (paper 2.1, 3): the robot-camera calibration ``T_R_K`` (and ``T_EF_CB``).

``python -m eegexp calibrate calibration.capture_dir=results/tiny/capture/calib out_dir=results/tiny/calibration``

Detects the checkerboard in every calibration frame (color registered into the depth frame
K), solves PnP for ``T_K_CB``, splits the good frames into solving and held-out pairs
(seeded), runs each configured method on the solving pairs and measures it on the held-out
ones (:mod:`eegexp.calibration.session`). Writes ``handeye.json``, ``report.csv`` and
``detections.csv`` (:mod:`eegexp.artifacts.calibration`).
"""

from __future__ import annotations

import logging
from pathlib import Path

import hydra
from omegaconf import DictConfig

from ..artifacts import calibration as art
from ..artifacts import capture as cap
from ..artifacts.layout import CalibrationDir
from ..calibration.session import calibrate_session
from ..calibration.settings import CalibrationSettings
from . import CONF_PATH, run_app, run_stage, settings

log = logging.getLogger("eegexp.calibrate")


def calibrate(cfg: DictConfig, progress: bool = True) -> dict:
    folder = Path(cfg.calibration.capture_dir)
    session = cap.session_frames(folder)
    truth = cap.read_truth_static(folder)  # the simulator's: each method's own error in the report
    cal = settings(CalibrationSettings, cfg.calibration)
    handeye, report, detections = calibrate_session(session, cal, int(cfg.seed), truth, progress)
    out = CalibrationDir(Path(cfg.out_dir))
    art.write_detections(out.detections, detections)
    art.write_report(out.report, report)
    art.write_handeye(out.handeye, handeye)
    log.info("calibration: %s (%d solving, %d held-out, %d dropped pairs) -> %s", handeye["method"],
             len(handeye["pairs"]["solve"]), len(handeye["pairs"]["eval"]), len(handeye["pairs"]["dropped"]),
             out.handeye)
    return handeye


@hydra.main(version_base="1.3", config_path=CONF_PATH, config_name="config")
def app(cfg: DictConfig) -> None:
    run_stage("calibrate", calibrate, cfg)


def main() -> None:
    run_app("calibrate", app)


if __name__ == "__main__":
    main()
