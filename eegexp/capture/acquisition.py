"""Driving a rig through a plan and recording what it sees (paper 2.1): stop-and-go and
continuous capture, the journal that makes a capture resumable, and the session's files.

Progress goes to ``journal.jsonl`` one line per frame (fsync'd after the frame's images are
on disk and linked into ``.kept/``), so an interrupted capture resumes where it stopped: no frame
lost, duplicated or out of order, even where its frames folder was removed (Snakemake removes the
declared outputs of a failed or killed job; the frames come back from ``.kept/``). A rerun of a
finished capture with the same plan re-captures nothing.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import platform
import sys
import time
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import cv2
import mne
import numpy as np
import open3d
import pandas as pd
from tqdm import tqdm

from .. import __version__
from ..artifacts import capture as cap
from ..artifacts.layout import CaptureDir
from ..core import geometry as geo
from ..core.errors import ArtifactError, ConfigError
from .planning import check_start
from .rig import Rig
from .rig.hardware import make_replay_rig, make_ur_rig
from .rig.ur import PoseLog, interpolate_poses
from .settings import ContinuousSettings
from .sim.rig import make_sim_rig

log = logging.getLogger("eegexp.capture")

RIG_BACKENDS = {"sim": make_sim_rig, "ur": make_ur_rig, "replay": make_replay_rig}


def make_rig(cfg, session: str) -> Rig:
    """The rig for one capture session, by ``rig.backend``: ``sim`` (the embedded default), ``ur``
    (a UR robot over ur-rtde with a Kinect V2 or RealSense camera) or ``replay`` (sessions recorded
    earlier). ``cfg`` is the composed config."""
    backend = cfg.rig.backend
    if backend not in RIG_BACKENDS:
        raise ConfigError(f"rig.backend: unknown backend {backend!r} (known: {list(RIG_BACKENDS)})")
    return RIG_BACKENDS[backend](cfg, session)


# --- journal ----------------------------------------------------------------------------

def plan_fingerprint(parts: dict, T_R_EF: np.ndarray, code: str | None) -> str:
    """Hash of everything that decides what a session's frames look like: ``parts`` (the config
    sections, plain data), the planned poses and, for the simulator, a hash of its code."""
    h = hashlib.sha256(json.dumps({"code": code, **parts}, sort_keys=True).encode())
    h.update(np.ascontiguousarray(np.round(T_R_EF, 9)).tobytes())
    return h.hexdigest()[:16]


def read_journal(out_dir: Path, fingerprint: str, reproducible: bool = False) -> list[dict]:
    """The frames already captured, in order; a torn last line or a frame whose images are gone (from the
    frames folder, and from ``.kept/``, which links them back) ends it.

    A journal of a different plan is an error (real frames are never overwritten), unless the
    rig is ``reproducible`` (the simulator): then the session is simply rendered anew.
    """
    cd = CaptureDir(out_dir)
    if not cd.journal.exists():
        return []
    head, lines = cap.read_journal_lines(cd)
    if head.get("plan") != fingerprint:
        if reproducible:
            log.warning("%s: plan, rig config or simulator changed; rendering the session anew", out_dir)
            return []
        raise ArtifactError(
            f"{cd.journal}: an earlier capture with a different plan or rig config is here "
            f"(journal {head.get('plan')!r}, now {fingerprint!r}); use another experiment_name or "
            f"move {out_dir} away. Nothing was overwritten."
        )
    rows: list[dict] = []
    for line in lines:
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            break  # torn write: the process died mid-line
        if row.get("frame") != len(rows) or cap.restore_frames(cd, [len(rows)]) < 1:
            break
        rows.append(row)
    return rows


def _start_journal(out_dir: Path, fingerprint: str, rows: list[dict]) -> Path:
    return cap.write_journal(out_dir, {"plan": fingerprint}, rows)


# --- capture ----------------------------------------------------------------------------

def _truth_record(truth: dict | None) -> dict | None:
    if truth is None:
        return None
    rec = {"T_R_EF": geo.T_to_pose(truth["T_R_EF"]).tolist(), "T_K_O": geo.T_to_pose(truth["T_K_O"]).tolist()}
    if "points_K" in truth:
        rec["electrodes"] = [
            [*map(float, p), float(uv[0]), float(uv[1]), bool(v), float(c)]
            for p, uv, v, c in zip(truth["points_K"], truth["pixels"], truth["visible"], truth["cos_view"])
        ]
    return rec


def check_first_move(rig: Rig, T_first: np.ndarray, limits, first: int) -> None:
    """Before anything moves: the robot's reported pose must lie inside ``rig.limits`` and the move
    from it to the plan's pose ``first`` is checked like every step of the plan."""
    T_now = rig.robot.current_pose()
    if T_now is not None:
        check_start(T_now, T_first, limits, first, label="rig.limits: first move")


def capture_frames(
    rig: Rig, T_R_EF_plan: np.ndarray, out_dir: Path, fingerprint: str, limits, png_compression: int = 1,
    progress: bool = True,
) -> list[dict]:
    """Drive the rig through the plan, resuming after the frames already in the journal.

    ``limits`` (``rig.limits``): the plan is checked already; here the first move, from where the
    robot stands, is checked before it is made. PNG encoding runs in a writer thread while the
    robot moves to the next pose and the camera grabs it; a frame enters the journal only once
    both its images are on disk.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    for stale in CaptureDir(out_dir).frames_dir.glob(".*.tmp"):
        stale.unlink()  # a write the last run did not finish; its frame is not in the journal
    rows = read_journal(out_dir, fingerprint, rig.reproducible)
    n = len(T_R_EF_plan)
    if rows:
        log.info("resuming %s at frame %d of %d", out_dir, len(rows), n)
    else:
        cap.forget_kept(out_dir)  # links of another plan's frames, or of none
    _start_journal(out_dir, fingerprint, rows)
    if len(rows) >= n:
        return rows[:n]
    check_first_move(rig, T_R_EF_plan[len(rows)], limits, len(rows))

    pending: tuple[dict, list[Future]] | None = None
    with open(CaptureDir(out_dir).journal, "a") as journal, ThreadPoolExecutor(max_workers=2) as pool, tqdm(
        total=n, initial=len(rows), desc=f"capture {out_dir.name}", unit="frame", disable=not progress,
        mininterval=0.2 if sys.stderr.isatty() else 10.0,  # a log file gets a line every 10 s, not a flood
    ) as bar:

        def commit() -> None:
            nonlocal pending
            if pending is None:
                return
            row, futures = pending
            pending = None
            for f in futures:
                f.result()  # re-raises a failed write: that frame is not journaled
            cap.keep_frames(out_dir, [row["frame"]])
            cap.append_journal(journal, row)
            rows.append(row)
            bar.update(1)

        try:
            for i in range(len(rows), n):
                rig.prepare(i)
                rig.robot.move_to(T_R_EF_plan[i])
                T_R_EF, t_pose = rig.robot.get_pose()
                frame = rig.camera.grab()
                row = {
                    "frame": i, "t_color": frame.t_color, "t_depth": frame.t_depth, "t_pose": float(t_pose),
                    "pose": geo.T_to_pose(T_R_EF).tolist(), "truth": _truth_record(rig.truth()),
                }
                commit()  # the previous frame, whose images were written meanwhile
                color_path, depth_path = CaptureDir(out_dir).frame_pngs(i)
                pending = (row, [pool.submit(cap.write_image, color_path, frame.color, png_compression),
                                 pool.submit(cap.write_image, depth_path, frame.depth, png_compression)])
            commit()
        except BaseException:
            rig.robot.stop()  # first: whatever else happens, the robot must not keep moving
            raise
        finally:
            # interrupted: keep the frame whose images are already being written
            if pending is not None:
                last = pending[0]["frame"]
                try:
                    commit()
                except Exception:
                    log.exception("frame %d could not be written; it will be captured again", last)
    return rows


def capture_continuous(
    rig: Rig, T_R_EF_plan: np.ndarray, out_dir: Path, fingerprint: str, cont: ContinuousSettings, limits,
    png_compression: int = 1, progress: bool = True,
) -> tuple[list[dict], bool, str | None]:
    """Frames stream while the robot moves along the plan without stopping; each frame's pose is
    interpolated from the logged pose stream at the frame's time (translation linear, rotation
    slerp). Frames farther than ``cont.max_pose_gap_s`` from any pose sample are dropped and
    counted. The move to the path's start is checked from where the robot stands (``limits``).

    Returns the rows, whether the capture was interrupted (Ctrl-C or a failure of the pose
    stream: the robot is stopped at once, the frames so far are kept) and, for a failure, why.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    cd = CaptureDir(out_dir)
    path = cd.journal
    if path.exists():
        head, lines = cap.read_journal_lines(cd)
        if head.get("plan") != fingerprint or not head.get("complete"):
            raise ArtifactError(f"{path}: an unfinished or different capture is here; a continuous capture cannot resume "
                                f"mid-path. Move {out_dir} away to capture anew. Nothing was overwritten.")
        rows = [json.loads(x) for x in lines]
        if cap.restore_frames(cd, [r["frame"] for r in rows]) < len(rows):
            raise ArtifactError(f"{path}: this continuous capture's images are gone (from {cd.frames_dir} and "
                                f"{cd.kept_dir}); move {out_dir} away to capture anew")
        if head.get("interrupted"):
            log.warning("%s: this continuous capture was interrupted and kept with %d frames; move the folder "
                        "away to capture the whole path anew", out_dir, len(rows))
        return rows, False, None
    cap.forget_kept(cd)
    robot = rig.robot
    check_first_move(rig, T_R_EF_plan[0], limits, 0)
    robot.move_to(T_R_EF_plan[0])  # to the start, stop-and-go
    poses = PoseLog(robot).start()
    grabbed: list[tuple[float, float, list[Future]]] = []
    interrupted = False
    with ThreadPoolExecutor(max_workers=2) as pool, tqdm(desc=f"capture {out_dir.name} (continuous)", unit="frame",
                                                          disable=not progress) as bar:
        try:
            robot.move_path(T_R_EF_plan[1:])
            last = -np.inf
            while robot.moving() and poses.error is None:
                frame = rig.camera.grab()
                if frame.t_depth - last < cont.frame_period_s:
                    continue
                last = frame.t_depth
                cpath, dpath = cd.frame_pngs(len(grabbed))
                grabbed.append((frame.t_color, frame.t_depth, [pool.submit(cap.write_image, cpath, frame.color, png_compression),
                                                               pool.submit(cap.write_image, dpath, frame.depth, png_compression)]))
                bar.update(1)
            if poses.error is not None:
                robot.stop()  # the pose stream failed: no frame from here on could get a pose
        except KeyboardInterrupt:
            robot.stop()
            interrupted = True
            log.warning("interrupted: the robot is stopped; saving the %d frames so far", len(grabbed))
        except BaseException:
            robot.stop()
            raise
        finally:
            # a pose sample after the last frame, so that it can be interpolated too
            deadline = time.monotonic() + 2 * cont.max_pose_gap_s
            while grabbed and poses.error is None and time.monotonic() < deadline and \
                    (not poses.t or poses.t[-1] < grabbed[-1][1]):
                time.sleep(0.001)
            poses.stop()
        for *_, futures in grabbed:
            for f in futures:
                f.result()
    if poses.error:
        log.error("%s: the robot was stopped; the frames so far are kept", poses.error)
        interrupted = True
    t_depth = np.array([g[1] for g in grabbed])
    T, ok = interpolate_poses(np.array(poses.t), np.array(poses.T).reshape(-1, 4, 4), t_depth, cont.max_pose_gap_s)
    rows = []
    for j, (t_c, t_d, _) in enumerate(grabbed):
        src = cd.frame_pngs(j)
        if not ok[j]:
            for p in src:
                p.unlink()
            continue
        dst = cd.frame_pngs(len(rows))
        for a, b in zip(src, dst):
            if a != b:
                os.replace(a, b)
        rows.append({"frame": len(rows), "t_color": float(t_c), "t_depth": float(t_d), "t_pose": float(t_d),
                     "pose": geo.T_to_pose(T[j]).tolist(), "truth": None})
    if len(grabbed) - len(rows):
        log.warning("dropped %d of %d frames: no logged pose within capture.continuous.max_pose_gap_s = %g s",
                    len(grabbed) - len(rows), len(grabbed), cont.max_pose_gap_s)
    cap.keep_frames(cd, [r["frame"] for r in rows])
    cap.write_journal(cd, {"plan": fingerprint, "complete": True, "interrupted": interrupted,
                           "dropped": len(grabbed) - len(rows), "reconnects": poses.reconnects,
                           "error": poses.error}, rows)
    return rows, interrupted, poses.error


def versions() -> dict:
    """The versions rig.json records: what decides how frames are rendered and stored."""
    return {"eegexp": __version__, "python": platform.python_version(), "numpy": np.__version__,
            "opencv": cv2.__version__, "open3d": open3d.__version__, "mne": mne.__version__}


def write_session(out_dir: Path, rows: list[dict], rig: Rig, session: str, fingerprint: str, mode: str,
                  config: dict) -> None:
    """Write camera.json, rig.json (``config``: the sections that decided the frames) and truth/
    from the journal, then frames.csv last: its presence means the session is complete."""
    frames = pd.DataFrame({
        "frame": [r["frame"] for r in rows],
        "t_color": [r["t_color"] for r in rows],
        "t_depth": [r["t_depth"] for r in rows],
        "t_pose": [r["t_pose"] for r in rows],
        **cap.pose_table(np.array([r["pose"] for r in rows], dtype=float).reshape(-1, 6)),
    })
    static = rig.truth_static()
    if static is not None:
        df = pd.DataFrame({"frame": frames["frame"],
                           **cap.pose_table(np.array([r["truth"]["T_R_EF"] for r in rows]).reshape(-1, 6)),
                           **cap.pose_table(np.array([r["truth"]["T_K_O"] for r in rows]).reshape(-1, 6), "K_")})
        electrodes = None
        if "electrode_names" in static:
            names = static["electrode_names"]
            electrodes = pd.DataFrame([
                {"frame": r["frame"], "electrode": names[j], "x": e[0], "y": e[1], "z": e[2],
                 "u": e[3], "v": e[4], "visible": e[5], "cos_view": e[6]}
                for r in rows for j, e in enumerate(r["truth"]["electrodes"])
            ])
        cap.write_truth(out_dir, static, df, electrodes)
    cap.write_camera(out_dir, rig.camera.model)
    cap.write_rig(out_dir, {**rig.info(), "session": session, "n_frames": len(rows), "plan": fingerprint,
                            "mode": mode, "versions": versions(), "config": config})
    cap.write_frames(out_dir, frames)
