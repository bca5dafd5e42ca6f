"""Capture stage (paper 2.1): move the flange through planned poses and record RGB-D frames.

``python -m eegexp.capture session=train out_dir=results/tiny/capture/train``

Writes, in ``out_dir``: ``frames/{i:06d}_color.png`` (8-bit RGB), ``frames/{i:06d}_depth.png``
(uint16 mm), ``frames.csv`` (frame, timestamps, the reported ``T_R_EF`` as x, y, z (mm),
rx, ry, rz (rad)), ``camera.json``, ``rig.json`` and, on the simulator, ``truth/``.

Progress goes to ``journal.jsonl`` one line per frame (fsync'd after the frame's images are
on disk), so an interrupted capture resumes where it stopped: no frame lost, duplicated or
out of order. A rerun of a finished capture with the same plan re-captures nothing.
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

import hydra
import numpy as np
import pandas as pd
from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

from . import __version__
from . import geometry as geo
from .app import CONF_PATH, run_stage
from .errors import ArtifactError, ConfigError, PlanError
from .io import atomic_write_text, read_csv, write_csv, write_json, write_png
from .rig import Rig, make_rig

log = logging.getLogger("eegexp.capture")

FRAME_COLUMNS = ["frame", "t_color", "t_depth", "t_pose", "x", "y", "z", "rx", "ry", "rz"]
POSE_COLUMNS = ["x", "y", "z", "rx", "ry", "rz"]
JOURNAL = "journal.jsonl"


def frame_paths(out_dir: Path, i: int) -> tuple[Path, Path]:
    """Color and depth PNG paths of frame ``i``."""
    return out_dir / "frames" / f"{i:06d}_color.png", out_dir / "frames" / f"{i:06d}_depth.png"


# --- planning ---------------------------------------------------------------------------

def plan_session(cfg: DictConfig, session: str) -> np.ndarray:
    """Planned flange poses ``T_R_EF`` (F, 4, 4) for a session: from ``capture.plan_file`` or sampled."""
    sess = cfg.capture.sessions[session]
    if cfg.capture.plan_file:
        path = Path(cfg.capture.plan_file)
        df = read_csv(path, POSE_COLUMNS)
        poses = df[POSE_COLUMNS].to_numpy(dtype=float)
        if not np.all(np.isfinite(poses)):
            bad = int(np.flatnonzero(~np.isfinite(poses).all(1))[0])
            raise PlanError(f"{path}: pose {bad} has non-finite values")
        if len(poses) != sess.n_frames:
            raise ConfigError(
                f"capture.sessions.{session}.n_frames: {sess.n_frames} but {path} holds {len(poses)} poses"
            )
        return geo.pose_to_T(poses)
    rng = np.random.default_rng([int(cfg.seed), int.from_bytes(session.encode(), "little"), 7])
    R_nominal = geo.rotvec_to_matrix(np.asarray(cfg.rig.limits.orientation.nominal_rotvec, dtype=float))
    ws = cfg.capture.workspace
    T = geo.sample_poses(rng, int(sess.n_frames), ws.center, ws.size, R_nominal, sess.orientation_limits_deg)
    if sess.start_at_home:  # the home pose first: all electrodes in clear view, the frame to annotate
        T[0] = geo.make_T(R_nominal, ws.center)
    if cfg.capture.order == "short_path":
        T = T[short_path_order(T[:, :3, 3])]
    return T


def short_path_order(p: np.ndarray) -> np.ndarray:
    """An order of the poses with short moves between consecutive ones, starting at the first:
    nearest neighbour, then 2-opt until no reversal of a stretch shortens the path. A real robot
    then travels a fraction of a random order's distance (and the largest single step shrinks)."""
    n = len(p)
    if n < 3:
        return np.arange(n)
    d = np.linalg.norm(p[:, None] - p[None], axis=2)
    order, left = [0], set(range(1, n))
    while left:
        last = order[-1]
        nxt = min(left, key=lambda j: d[last, j])
        order.append(nxt)
        left.remove(nxt)
    order = np.array(order)
    improved = True
    while improved:
        improved = False
        for i in range(1, n - 1):
            a, b = order[i - 1], order[i]
            # reversing order[i..k] replaces edges (a,b) and (c,e) by (a,c) and (b,e); the path end is free
            c = order[i + 1 :]
            e = np.r_[order[i + 2 :], -1]
            gain = d[a, b] + np.where(e >= 0, d[c, np.maximum(e, 0)], 0.0) - d[a, c] - np.where(e >= 0, d[b, np.maximum(e, 0)], 0.0)
            k = int(np.argmax(gain))
            if gain[k] > 1e-9:
                order[i : i + 2 + k] = order[i : i + 2 + k][::-1]
                improved = True
    return order


def check_plan(T_R_EF: np.ndarray, limits, label: str = "plan") -> None:
    """Refuse a plan with any pose outside the safety envelope, before the first move.

    ``limits`` is ``rig.limits``: the workspace box of flange positions (R, mm), the
    orientation limits about the nominal orientation (intrinsic XYZ, degrees) and an
    optional maximum step between consecutive poses (mm).
    """
    T_R_EF = np.asarray(T_R_EF, dtype=float)
    if T_R_EF.ndim != 3 or T_R_EF.shape[1:] != (4, 4) or len(T_R_EF) == 0:
        raise PlanError(f"{label}: expected (F, 4, 4) poses, got shape {T_R_EF.shape}")
    bad = np.flatnonzero(~np.isfinite(T_R_EF).reshape(len(T_R_EF), -1).all(1))
    if bad.size:
        raise PlanError(f"{label}: pose {int(bad[0])} has non-finite values")
    c = np.asarray(limits.workspace.center, dtype=float)
    half = np.asarray(limits.workspace.size, dtype=float) / 2.0
    p = T_R_EF[:, :3, 3]
    out = np.abs(p - c) > half + 1e-6
    if out.any():
        i, ax = map(int, np.argwhere(out)[0])
        raise PlanError(
            f"{label}: pose {i} at {np.round(p[i], 1).tolist()} mm leaves rig.limits.workspace along "
            f"{'xyz'[ax]} (allowed {c[ax]:g} +- {half[ax]:g} mm)"
        )
    R_nom = geo.rotvec_to_matrix(np.asarray(limits.orientation.nominal_rotvec, dtype=float))
    dev = geo.orientation_deviation_deg(R_nom, T_R_EF[:, :3, :3])
    lim = np.asarray(limits.orientation.limits_deg, dtype=float)
    out = np.abs(dev) > lim + 1e-6
    if out.any():
        i, ax = map(int, np.argwhere(out)[0])
        raise PlanError(
            f"{label}: pose {i} rotates {dev[i, ax]:.1f} deg about the flange {'xyz'[ax]} axis, beyond "
            f"rig.limits.orientation.limits_deg[{ax}] = {lim[ax]:g}"
        )
    if limits.max_step_mm is not None and len(p) > 1:
        steps = np.linalg.norm(np.diff(p, axis=0), axis=1)
        i = int(np.argmax(steps))
        if steps[i] > limits.max_step_mm:
            raise PlanError(
                f"{label}: step from pose {i} to {i + 1} is {steps[i]:.1f} mm, above rig.limits.max_step_mm = "
                f"{limits.max_step_mm:g}"
            )


# --- journal ----------------------------------------------------------------------------

def plan_fingerprint(cfg: DictConfig, session: str, T_R_EF: np.ndarray, rig: Rig | None = None) -> str:
    """Hash of everything that decides what a session's frames look like (for the simulator, its code too)."""
    parts = {
        "code": rig.code_fingerprint() if rig is not None else None,
        "session": session,
        "seed": cfg.seed,
        "rig": OmegaConf.to_container(cfg.rig, resolve=True),
        "cap": OmegaConf.to_container(cfg.cap, resolve=True),
        "checkerboard": OmegaConf.to_container(cfg.calibration.checkerboard, resolve=True),
        "session_cfg": OmegaConf.to_container(cfg.capture.sessions[session], resolve=True),
    }
    h = hashlib.sha256(json.dumps(parts, sort_keys=True).encode())
    h.update(np.ascontiguousarray(np.round(T_R_EF, 9)).tobytes())
    return h.hexdigest()[:16]


def read_journal(out_dir: Path, fingerprint: str, reproducible: bool = False) -> list[dict]:
    """The frames already captured, in order; a torn last line or a frame whose images are gone ends it.

    A journal of a different plan is an error (real frames are never overwritten), unless the
    rig is ``reproducible`` (the simulator): then the session is simply rendered anew.
    """
    path = out_dir / JOURNAL
    if not path.exists():
        return []
    lines = path.read_text().splitlines()
    try:
        head = json.loads(lines[0]) if lines else {}
    except json.JSONDecodeError:
        head = {}
    if head.get("plan") != fingerprint:
        if reproducible:
            log.warning("%s: plan, rig config or simulator changed; rendering the session anew", out_dir)
            return []
        raise ArtifactError(
            f"{path}: an earlier capture with a different plan or rig config is here "
            f"(journal {head.get('plan')!r}, now {fingerprint!r}); use another experiment_name or "
            f"move {out_dir} away. Nothing was overwritten."
        )
    rows: list[dict] = []
    for line in lines[1:]:
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            break  # torn write: the process died mid-line
        if row.get("frame") != len(rows) or not all(p.exists() for p in frame_paths(out_dir, len(rows))):
            break
        rows.append(row)
    return rows


def _start_journal(out_dir: Path, fingerprint: str, rows: list[dict]) -> Path:
    text = json.dumps({"plan": fingerprint}) + "\n" + "".join(json.dumps(r) + "\n" for r in rows)
    return atomic_write_text(out_dir / JOURNAL, text)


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


def capture_frames(
    rig: Rig, T_R_EF_plan: np.ndarray, out_dir: Path, fingerprint: str, png_compression: int = 1,
    progress: bool = True,
) -> list[dict]:
    """Drive the rig through the plan, resuming after the frames already in the journal.

    PNG encoding runs in a writer thread while the robot moves to the next pose and the
    camera grabs it; a frame enters the journal only once both its images are on disk.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    for stale in (out_dir / "frames").glob(".*.tmp"):
        stale.unlink()  # a write the last run did not finish; its frame is not in the journal
    rows = read_journal(out_dir, fingerprint, rig.reproducible)
    n = len(T_R_EF_plan)
    if rows:
        log.info("resuming %s at frame %d of %d", out_dir, len(rows), n)
    _start_journal(out_dir, fingerprint, rows)
    if len(rows) >= n:
        return rows[:n]

    pending: tuple[dict, list[Future]] | None = None
    with open(out_dir / JOURNAL, "a") as journal, ThreadPoolExecutor(max_workers=2) as pool, tqdm(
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
            journal.write(json.dumps(row) + "\n")
            journal.flush()
            os.fsync(journal.fileno())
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
                color_path, depth_path = frame_paths(out_dir, i)
                pending = (row, [pool.submit(write_png, color_path, frame.color, png_compression),
                                 pool.submit(write_png, depth_path, frame.depth, png_compression)])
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
    rig: Rig, T_R_EF_plan: np.ndarray, out_dir: Path, fingerprint: str, cont, attempts: int,
    png_compression: int = 1, progress: bool = True,
) -> tuple[list[dict], bool]:
    """Frames stream while the robot moves along the plan without stopping; each frame's pose is
    interpolated from the logged pose stream at the frame's time (translation linear, rotation
    slerp). Frames farther than ``cont.max_pose_gap_s`` from any pose sample are dropped and
    counted. Returns the rows and whether the capture was interrupted (its frames are kept).
    """
    from .rig.ur import PoseLog, interpolate_poses

    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / JOURNAL
    if path.exists():
        lines = path.read_text().splitlines()
        head = json.loads(lines[0]) if lines else {}
        if head.get("plan") == fingerprint and head.get("complete"):
            return [json.loads(x) for x in lines[1:]], False
        raise ArtifactError(f"{path}: an unfinished or different capture is here; a continuous capture cannot resume "
                            f"mid-path. Move {out_dir} away to capture anew. Nothing was overwritten.")
    robot = rig.robot
    robot.move_to(T_R_EF_plan[0])  # to the start, stop-and-go
    poses = PoseLog(robot, attempts).start()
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
                cpath, dpath = frame_paths(out_dir, len(grabbed))
                grabbed.append((frame.t_color, frame.t_depth, [pool.submit(write_png, cpath, frame.color, png_compression),
                                                               pool.submit(write_png, dpath, frame.depth, png_compression)]))
                bar.update(1)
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
        log.error("%s: the capture stopped early; the frames so far are kept", poses.error)
        interrupted = True
    t_depth = np.array([g[1] for g in grabbed])
    T, ok = interpolate_poses(np.array(poses.t), np.array(poses.T).reshape(-1, 4, 4), t_depth, cont.max_pose_gap_s)
    rows = []
    for j, (t_c, t_d, _) in enumerate(grabbed):
        src = frame_paths(out_dir, j)
        if not ok[j]:
            for p in src:
                p.unlink()
            continue
        dst = frame_paths(out_dir, len(rows))
        for a, b in zip(src, dst):
            if a != b:
                os.replace(a, b)
        rows.append({"frame": len(rows), "t_color": float(t_c), "t_depth": float(t_d), "t_pose": float(t_d),
                     "pose": geo.T_to_pose(T[j]).tolist(), "truth": None})
    if len(grabbed) - len(rows):
        log.warning("dropped %d of %d frames: no logged pose within capture.continuous.max_pose_gap_s = %g s",
                    len(grabbed) - len(rows), len(grabbed), cont.max_pose_gap_s)
    text = json.dumps({"plan": fingerprint, "complete": True, "interrupted": interrupted,
                       "dropped": len(grabbed) - len(rows), "reconnects": poses.reconnects}) + "\n"
    atomic_write_text(path, text + "".join(json.dumps(r) + "\n" for r in rows))
    return rows, interrupted


def print_plan(T_R_EF: np.ndarray, session: str, cfg: DictConfig) -> None:
    """The dry run: the checked plan, one line a pose, and what would drive it."""
    p = geo.T_to_pose(T_R_EF)
    steps = np.r_[0.0, np.linalg.norm(np.diff(T_R_EF[:, :3, 3], axis=0), axis=1)]
    where = cfg.rig.robot.host if cfg.rig.backend == "ur" else cfg.rig.backend
    print(f"dry run: {len(p)} poses of session {session} passed the safety checks (rig.limits); {cfg.capture.mode} "
          f"on {where}; nothing connected, nothing moved")
    print(f"{'pose':>5} {'x':>8} {'y':>8} {'z':>8} {'rx':>7} {'ry':>7} {'rz':>7} {'step':>7}   (mm, rad)")
    for i, (row, st) in enumerate(zip(p, steps)):
        print(f"{i:5d} {row[0]:8.1f} {row[1]:8.1f} {row[2]:8.1f} {row[3]:7.3f} {row[4]:7.3f} {row[5]:7.3f} {st:7.1f}")


def _versions() -> dict:
    import cv2
    import open3d

    v = {"eegexp": __version__, "python": platform.python_version(), "numpy": np.__version__,
         "opencv": cv2.__version__, "open3d": open3d.__version__}
    try:
        import mne

        v["mne"] = mne.__version__
    except ImportError:
        pass
    return v


def write_session(out_dir: Path, rows: list[dict], rig: Rig, cfg: DictConfig, session: str, fingerprint: str) -> None:
    """Write frames.csv, camera.json, rig.json and truth/ from the journal (frames.csv last)."""
    poses = np.array([r["pose"] for r in rows], dtype=float).reshape(-1, 6)
    frames = pd.DataFrame({
        "frame": [r["frame"] for r in rows],
        "t_color": [r["t_color"] for r in rows],
        "t_depth": [r["t_depth"] for r in rows],
        "t_pose": [r["t_pose"] for r in rows],
    })
    for k, c in enumerate(POSE_COLUMNS):
        frames[c] = poses[:, k]
    static = rig.truth_static()
    if static is not None:
        truth_dir = out_dir / "truth"
        write_json(truth_dir / "static.json", static)
        tp = np.array([r["truth"]["T_R_EF"] for r in rows]).reshape(-1, 6)
        to = np.array([r["truth"]["T_K_O"] for r in rows]).reshape(-1, 6)
        df = pd.DataFrame({"frame": frames["frame"]})
        for k, c in enumerate(POSE_COLUMNS):
            df[c] = tp[:, k]
        for k, c in enumerate(POSE_COLUMNS):
            df[f"K_{c}"] = to[:, k]  # T_K_H (head) or T_K_CB (checkerboard)
        write_csv(truth_dir / "poses.csv", df)
        if "electrode_names" in static:
            names = static["electrode_names"]
            recs = [
                {"frame": r["frame"], "electrode": names[j], "x": e[0], "y": e[1], "z": e[2],
                 "u": e[3], "v": e[4], "visible": e[5], "cos_view": e[6]}
                for r in rows for j, e in enumerate(r["truth"]["electrodes"])
            ]
            write_csv(truth_dir / "electrodes.csv", pd.DataFrame(recs))
    write_json(out_dir / "camera.json", rig.camera.model.to_dict())
    write_json(out_dir / "rig.json", {
        **rig.info(),
        "session": session,
        "n_frames": len(rows),
        "plan": fingerprint,
        "mode": cfg.capture.mode,
        "versions": _versions(),
        "config": {
            "seed": cfg.seed,
            "rig": OmegaConf.to_container(cfg.rig, resolve=True),
            "cap": OmegaConf.to_container(cfg.cap, resolve=True),
            "checkerboard": OmegaConf.to_container(cfg.calibration.checkerboard, resolve=True),
            "session": OmegaConf.to_container(cfg.capture.sessions[session], resolve=True),
            "workspace": OmegaConf.to_container(cfg.capture.workspace, resolve=True),
        },
    })
    write_csv(out_dir / "frames.csv", frames[FRAME_COLUMNS])


def capture(cfg: DictConfig, progress: bool = True) -> Path | None:
    """Plan, check and capture one session (``cfg.session``) into ``cfg.out_dir``; returns the folder
    (None for a dry run, which prints the checked plan and touches nothing)."""
    session = cfg.session
    out_dir = Path(cfg.out_dir)
    if cfg.rig.backend == "replay":  # the plan is what was recorded
        from .rig.hardware import Recording, replay_session_dir

        T_R_EF = Recording(replay_session_dir(cfg.rig.camera.replay_dir, session)).plan()
    else:
        T_R_EF = plan_session(cfg, session)
    check_plan(T_R_EF, cfg.rig.limits, label=f"capture.sessions.{session} plan")
    if cfg.capture.dry_run:
        print_plan(T_R_EF, session, cfg)
        return None
    rig = make_rig(cfg, session)
    fingerprint = plan_fingerprint(cfg, session, T_R_EF, rig)
    interrupted = False
    try:
        if cfg.capture.mode == "continuous":
            rows, interrupted = capture_continuous(rig, T_R_EF, out_dir, fingerprint, cfg.capture.continuous,
                                                   int(cfg.rig.robot.reconnect_attempts),
                                                   int(cfg.capture.png_compression), progress)
        else:
            rows = capture_frames(rig, T_R_EF, out_dir, fingerprint, int(cfg.capture.png_compression), progress)
    except KeyboardInterrupt:
        n = len(read_journal(out_dir, fingerprint, rig.reproducible))
        log.warning("interrupted: %d of %d frames are saved in %s; rerun to resume", n, len(T_R_EF), out_dir)
        raise
    finally:
        rig.close()
    write_session(out_dir, rows, rig, cfg, session, fingerprint)
    log.info("captured %d frames into %s", len(rows), out_dir)
    if interrupted:
        raise KeyboardInterrupt
    return out_dir


@hydra.main(version_base="1.3", config_path=CONF_PATH, config_name="config")
def main(cfg: DictConfig) -> None:
    run_stage("capture", capture, cfg)


if __name__ == "__main__":
    main()
