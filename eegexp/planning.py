"""Pose planning for a capture session (paper 2.1) and the safety checks every plan passes before
the robot's first move.

Poses are ``T_R_EF`` (F, 4, 4): the flange in the robot base, mm. A plan is read from a CSV
(``capture.plan_file``: x, y, z, rx, ry, rz per row) or sampled uniformly in the workspace box
with orientations within the session's limits about the nominal one.
"""

from __future__ import annotations

import numpy as np

from . import geometry as geo
from .artifacts.capture import read_plan
from .errors import ConfigError, PlanError


def plan_session(cfg, session: str) -> np.ndarray:
    """Planned flange poses ``T_R_EF`` (F, 4, 4) for a session: from ``capture.plan_file`` or sampled."""
    sess = cfg.capture.sessions[session]
    if cfg.capture.plan_file:
        T = read_plan(cfg.capture.plan_file)
        if len(T) != sess.n_frames:
            raise ConfigError(
                f"capture.sessions.{session}.n_frames: {sess.n_frames} but {cfg.capture.plan_file} holds {len(T)} poses"
            )
        return T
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



def format_plan(T_R_EF: np.ndarray, session: str, mode: str, where: str) -> str:
    """The dry run's text: the checked plan, one line a pose, and what would drive it."""
    p = geo.T_to_pose(T_R_EF)
    steps = np.r_[0.0, np.linalg.norm(np.diff(T_R_EF[:, :3, 3], axis=0), axis=1)]
    lines = [f"dry run: {len(p)} poses of session {session} passed the safety checks (rig.limits); {mode} "
             f"on {where}; nothing connected, nothing moved",
             f"{'pose':>5} {'x':>8} {'y':>8} {'z':>8} {'rx':>7} {'ry':>7} {'rz':>7} {'step':>7}   (mm, rad)"]
    lines += [f"{i:5d} {row[0]:8.1f} {row[1]:8.1f} {row[2]:8.1f} {row[3]:7.3f} {row[4]:7.3f} {row[5]:7.3f} {st:7.1f}"
              for i, (row, st) in enumerate(zip(p, steps))]
    return "\n".join(lines)


