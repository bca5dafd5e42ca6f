"""Capture stage (paper 2.1): move the flange through planned poses and record RGB-D frames.

``python -m eegexp capture session=train out_dir=results/tiny/capture/train``

Writes the session folder of :mod:`eegexp.artifacts.capture` (frames, frames.csv, camera.json,
rig.json, journal.jsonl, and on the simulator truth/); an interrupted capture resumes.
"""

from __future__ import annotations

import logging
from pathlib import Path

import hydra
import numpy as np
from omegaconf import DictConfig, OmegaConf

from ..artifacts.capture import read_plan
from ..capture.acquisition import capture_continuous, capture_frames, make_rig, plan_fingerprint, read_journal, write_session
from ..capture.planning import check_plan, format_plan, plan_session
from ..capture.rig.hardware import Recording, replay_session_dir
from ..capture.rig.ur import RigError
from ..capture.settings import CaptureSettings
from ..core.errors import ConfigError
from . import CONF_PATH, run_app, run_stage, settings

log = logging.getLogger("eegexp.capture")


# how long the robot backend waits and retries: they decide whether a capture goes on, never what a frame
# holds, so a capture stopped by a stall resumes after the limit is raised
PATIENCE_KEYS = ("connect_timeout_s", "settle_timeout_s", "reconnect_attempts", "stall_timeout_s")


def _sections(cfg: DictConfig, session: str) -> dict:
    """The config sections that decide a session's frames, as plain data."""
    c = lambda node: OmegaConf.to_container(node, resolve=True)  # noqa: E731
    rig = c(cfg.rig)
    if rig.get("robot"):
        rig["robot"] = {k: v for k, v in rig["robot"].items() if k not in PATIENCE_KEYS}
    return {"session_name": session, "seed": cfg.seed, "rig": rig, "eeg_cap": c(cfg.eeg_cap),
            "checkerboard": c(cfg.calibration.checkerboard), "session": c(cfg.capture.sessions[session])}


def planned_poses(cfg: DictConfig, session: str, cs: CaptureSettings | None = None) -> np.ndarray:
    """The flange poses ``T_R_EF`` (F, 4, 4) a session visits: those of ``capture.plan_file`` (as many as
    the session's frames), else sampled in the workspace (``cs``: ``cfg.capture`` as its settings)."""
    cs = cs or settings(CaptureSettings, cfg.capture)
    if cfg.capture.plan_file:
        T = read_plan(cfg.capture.plan_file)
        if len(T) != cs.sessions[session].n_frames:
            raise ConfigError(f"capture.sessions.{session}.n_frames: {cs.sessions[session].n_frames} but "
                              f"{cfg.capture.plan_file} holds {len(T)} poses")
        return T
    return plan_session(session, cs, list(cfg.rig.limits.orientation.nominal_rotvec), int(cfg.seed))


def capture(cfg: DictConfig, progress: bool = True) -> Path | None:
    """Plan, check and capture one session (``cfg.session``) into ``cfg.out_dir``; returns the folder
    (None for a dry run, which prints the checked plan and touches nothing)."""
    session = cfg.session
    out_dir = Path(cfg.out_dir)
    cs = settings(CaptureSettings, cfg.capture)
    if cfg.rig.backend == "replay":  # the plan is what was recorded
        T_R_EF = Recording(replay_session_dir(cfg.rig.camera.replay_dir, session)).plan()
    else:
        T_R_EF = planned_poses(cfg, session, cs)
    check_plan(T_R_EF, cfg.rig.limits, label=f"capture.sessions.{session} plan")
    if cfg.capture.dry_run:
        where = cfg.rig.robot.host if cfg.rig.backend == "ur" else cfg.rig.backend
        print(format_plan(T_R_EF, session, cfg.capture.mode, where))
        return None
    rig = make_rig(cfg, session)
    sections = _sections(cfg, session)
    fingerprint = plan_fingerprint(sections, T_R_EF, rig.code_fingerprint())
    interrupted, error = False, None
    try:
        if cs.mode == "continuous":
            rows, interrupted, error = capture_continuous(rig, T_R_EF, out_dir, fingerprint, cs.continuous,
                                                          cfg.rig.limits, cs.png_compression, progress)
        else:
            rows = capture_frames(rig, T_R_EF, out_dir, fingerprint, cfg.rig.limits, cs.png_compression, progress)
    except KeyboardInterrupt:
        n = len(read_journal(out_dir, fingerprint, rig.reproducible))
        log.warning("interrupted: %d of %d frames are saved in %s; rerun to resume", n, len(T_R_EF), out_dir)
        raise
    finally:
        rig.close()
    snapshot = {**sections, "workspace": OmegaConf.to_container(cfg.capture.workspace, resolve=True)}
    write_session(out_dir, rows, rig, session, fingerprint, cfg.capture.mode, snapshot)
    log.info("captured %d frames into %s", len(rows), out_dir)
    if error is not None:
        raise RigError(f"{error}: the robot was stopped; the {len(rows)} frames before are kept in {out_dir}")
    if interrupted:
        raise KeyboardInterrupt
    return out_dir


@hydra.main(version_base="1.3", config_path=CONF_PATH, config_name="config")
def app(cfg: DictConfig) -> None:
    run_stage("capture", capture, cfg)


def main() -> None:
    run_app("capture", app)


if __name__ == "__main__":
    main()
