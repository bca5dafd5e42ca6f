"""Pose planning for a capture session (paper 2.1) and the safety checks every plan passes before
the robot's first move.

Poses are ``T_R_EF`` (F, 4, 4): the flange in the robot base, mm. A plan is sampled uniformly in the
workspace box with orientations within the session's limits about the nominal one (the capture stage
reads a plan of ``capture.plan_file`` instead, where one is given).
"""

from __future__ import annotations

import numpy as np

from ..core import geometry as geo
from ..core.errors import PlanError
from .settings import CaptureSettings


def plan_session(session: str, capture: CaptureSettings, nominal_rotvec: list[float], seed: int) -> np.ndarray:
    """Planned flange poses ``T_R_EF`` (F, 4, 4) of ``capture.sessions[session]``, sampled (seeded by the
    study's seed and the session's name) about the rig's nominal orientation ``nominal_rotvec``."""
    sess = capture.sessions[session]
    rng = np.random.default_rng([int(seed), int.from_bytes(session.encode(), "little"), 7])
    R_nominal = geo.rotvec_to_matrix(np.asarray(nominal_rotvec, dtype=float))
    ws = capture.workspace
    T = geo.sample_poses(rng, int(sess.n_frames), ws.center, ws.size, R_nominal, sess.orientation_limits_deg)
    if sess.start_at_home:  # the home pose first: all electrodes in clear view, the frame to annotate
        T[0] = geo.make_T(R_nominal, ws.center)
    if capture.order == "short_path":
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


def check_plan(T_R_EF: np.ndarray, limits, label: str = "plan", names: list[str] | None = None) -> None:
    """Refuse a plan with any pose or any move outside the safety envelope, before the first move.

    ``limits`` is ``rig.limits``: the workspace box of flange positions (R, mm), the
    orientation limits about the nominal orientation (intrinsic XYZ, degrees) and an
    optional maximum step between consecutive poses (mm). Each move between consecutive poses
    is checked along its way too, as the robot drives it (``moveL``: the position on the
    straight line, the orientation on the shortest rotation between the two), so an orientation
    that leaves the limits halfway is refused although both ends are inside. ``names`` names
    the poses in the messages (default ``pose i``).
    """
    T_R_EF = np.asarray(T_R_EF, dtype=float)
    if T_R_EF.ndim != 3 or T_R_EF.shape[1:] != (4, 4) or len(T_R_EF) == 0:
        raise PlanError(f"{label}: expected (F, 4, 4) poses, got shape {T_R_EF.shape}")
    name = (lambda i: names[i]) if names is not None else (lambda i: f"pose {i}")  # noqa: E731
    bad = np.flatnonzero(~np.isfinite(T_R_EF).reshape(len(T_R_EF), -1).all(1))
    if bad.size:
        raise PlanError(f"{label}: {name(int(bad[0]))} has non-finite values")
    if (bad := _outside(T_R_EF, limits)) is not None:
        raise PlanError(f"{label}: {name(bad[0])} {bad[1]}")
    p = T_R_EF[:, :3, 3]
    if limits.max_step_mm is not None and len(p) > 1:
        steps = np.linalg.norm(np.diff(p, axis=0), axis=1)
        i = int(np.argmax(steps))
        if steps[i] > limits.max_step_mm:
            raise PlanError(
                f"{label}: step from {name(i)} to {name(i + 1)} is {steps[i]:.1f} mm, above rig.limits.max_step_mm = "
                f"{limits.max_step_mm:g}"
            )
    if len(p) > 1:
        samples, seg, frac = move_samples(T_R_EF)
        if (bad := _outside(samples, limits)) is not None:
            j, why = bad
            raise PlanError(f"{label}: the move from {name(int(seg[j]))} to {name(int(seg[j]) + 1)}, "
                            f"{frac[j]:.0%} of the way, {why}")


def check_start(T_now: np.ndarray, T_first: np.ndarray, limits, first: int, label: str = "first move") -> None:
    """Before the first move: the pose the robot reports now must lie inside the envelope, and the
    move from it to the plan's pose ``first`` is checked like any step of the plan."""
    T_now = np.asarray(T_now, dtype=float)
    where = np.round(T_now[:3, 3], 1).tolist()
    try:
        check_plan(T_now[None], limits, label, names=[f"the robot's current pose ({where} mm)"])
    except PlanError as e:
        raise PlanError(f"{e}: move the robot into rig.limits by hand (teach pendant) before capturing; "
                        "nothing moved") from None
    check_plan(np.stack([T_now, T_first]), limits, label,
               names=[f"the robot's current pose ({where} mm)", f"pose {first} of the plan"])


def move_samples(T_R_EF: np.ndarray, max_deg: float = 1.0, max_mm: float = 5.0):
    """Poses along the moves between consecutive poses, as ``moveL`` drives them: position on the
    line, orientation on the geodesic (slerp), at most ``max_deg`` and ``max_mm`` apart.
    Returns ``(T (S, 4, 4), segment index (S,), fraction of the way (S,))``, the ends excluded."""
    from scipy.spatial.transform import Rotation

    R = Rotation.from_matrix(T_R_EF[:, :3, :3])
    rel = (R[:-1].inv() * R[1:]).as_rotvec()  # a -> b in a's frame
    p = T_R_EF[:, :3, 3]
    d = p[1:] - p[:-1]
    n = np.maximum(np.ceil(np.maximum(np.degrees(np.linalg.norm(rel, axis=1)) / max_deg,
                                      np.linalg.norm(d, axis=1) / max_mm)), 1).astype(int)
    seg = np.repeat(np.arange(len(n)), n - 1)
    if seg.size == 0:
        return np.zeros((0, 4, 4)), seg, np.zeros(0)
    k = np.concatenate([np.arange(1, m) for m in n])
    frac = k / n[seg]
    Rs = R[:-1][seg] * Rotation.from_rotvec(rel[seg] * frac[:, None])
    return geo.make_T(Rs.as_matrix(), p[seg] + d[seg] * frac[:, None]), seg, frac


def _outside(T_R_EF: np.ndarray, limits) -> tuple[int, str] | None:
    """``(index, why)`` of the first pose outside the workspace box or the orientation limits, else None."""
    c = np.asarray(limits.workspace.center, dtype=float)
    half = np.asarray(limits.workspace.size, dtype=float) / 2.0
    p = T_R_EF[:, :3, 3]
    out = np.abs(p - c) > half + 1e-6
    if out.any():
        i, ax = map(int, np.argwhere(out)[0])
        return i, (f"at {np.round(p[i], 1).tolist()} mm leaves rig.limits.workspace along "
                   f"{'xyz'[ax]} (allowed {c[ax]:g} +- {half[ax]:g} mm)")
    R_nom = geo.rotvec_to_matrix(np.asarray(limits.orientation.nominal_rotvec, dtype=float))
    dev = geo.orientation_deviation_deg(R_nom, T_R_EF[:, :3, :3])
    lim = np.asarray(limits.orientation.limits_deg, dtype=float)
    out = np.abs(dev) > lim + 1e-6
    if out.any():
        i, ax = map(int, np.argwhere(out)[0])
        return i, (f"rotates {dev[i, ax]:.1f} deg about the flange {'xyz'[ax]} axis, beyond "
                   f"rig.limits.orientation.limits_deg[{ax}] = {lim[ax]:g}")
    return None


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


