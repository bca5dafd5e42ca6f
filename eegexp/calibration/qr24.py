"""QR24: simultaneous robot-world / tool-flange calibration (Ernst et al., 2012).

F. Ernst, L. Richter, L. Matthäus, V. Martens, R. Bruder, A. Schlaefer, A. Schweikard,
"Non-orthogonal tool/flange and robot/world calibration", Int. J. Med. Robotics Comput.
Assist. Surg. 8 (2012) 407-420.

In the paper's notation the robot poses ``M_i`` (flange in robot base) and the tracking
poses ``N_i`` (marker in tracker) satisfy ``M_i X = Y N_i`` with X the marker in the flange
and Y the tracker in the robot base. Here M_i = T_R_EF_i, N_i = T_K_CB_i (checkerboard in the
depth camera, from PnP), X = T_EF_CB and Y = T_R_K.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import solve_triangular

from ..core import geometry as geo
from ..core.errors import EegexpError


class CalibrationError(EegexpError):
    """The calibration input cannot give a well-posed solution (message says why)."""


def check_pairs(T_R_EF: list[np.ndarray] | np.ndarray, T_K_CB: list[np.ndarray] | np.ndarray,
                min_pairs: int = 3, min_spread: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """Validate pose pairs: counts, shapes, finiteness and rotation diversity.

    Rotation diversity: the rotation axes of the robot's motions relative to the first pose
    must span more than one direction. With all rotations about one axis (or parallel axes)
    the rotation part is fixed only up to a rotation about that axis and the translation
    along it is unobservable. ``min_spread`` bounds the ratio of the second to the first
    singular value of the stacked, angle-weighted axes.
    """
    A = np.asarray(T_R_EF, dtype=float)
    B = np.asarray(T_K_CB, dtype=float)
    if A.ndim != 3 or A.shape[1:] != (4, 4) or B.ndim != 3 or B.shape[1:] != (4, 4):
        raise CalibrationError(f"expected lists of 4x4 poses, got shapes {A.shape} and {B.shape}")
    if len(A) != len(B):
        raise CalibrationError(f"mismatched counts: {len(A)} robot poses but {len(B)} camera poses")
    if len(A) < min_pairs:
        raise CalibrationError(f"{len(A)} pose pairs; at least {min_pairs} are needed")
    for name, T in (("robot", A), ("camera", B)):
        bad = np.flatnonzero(~np.isfinite(T).reshape(len(T), -1).all(1))
        if bad.size:
            raise CalibrationError(f"{name} pose {int(bad[0])} has non-finite values")
    rel = np.swapaxes(A[:1, :3, :3], -1, -2) @ A[1:, :3, :3]
    rv = geo.matrix_to_rotvec(rel)
    s = np.linalg.svd(rv, compute_uv=False) if len(rv) else np.zeros(1)
    if s[0] < np.radians(1.0) or len(s) < 2 or s[1] / s[0] < min_spread:
        raise CalibrationError(
            "the robot's rotations are (nearly) all about one axis (axis spread "
            f"{(s[1] / s[0]) if len(s) > 1 and s[0] > 0 else 0.0:.3f} < {min_spread}): the calibration is degenerate; "
            "capture poses rotated about at least two different axes"
        )
    return A, B


def qr24(T_R_EF: list[np.ndarray] | np.ndarray, T_K_CB: list[np.ndarray] | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Solve ``T_R_EF_i @ T_EF_CB = T_R_K @ T_K_CB_i`` for ``(T_R_K, T_EF_CB)`` (4x4, mm).

    The linear system, as Ernst et al. set it up: from ``M_i X = Y N_i`` follows
    ``M_i X N_i^-1 = Y``. Treat X and Y as general affine maps, their top 3x4 blocks
    ``X~ = [R_X | t_X]`` and ``Y~ = [R_Y | t_Y]`` holding 24 unknowns
    ``w = [vec(X~), vec(Y~)]`` (vec stacks columns, so ``vec(X~) = [vec(R_X), t_X]``).
    With ``M_i = [R_M t_M; 0 1]``, the top 3x4 block of ``M_i X N_i^-1`` is
    ``R_M X~ N_i^-1 + t_M e4^T`` (the last row of ``N_i^-1`` is ``e4^T``), so each pair gives
    12 linear equations

        (N_i^-T kron R_M) vec(X~) - I_12 vec(Y~) = -vec(t_M e4^T),

    i.e. ``A_i = [N_i^-T kron R_M, -I_12]`` and ``b_i = [0 (9), -t_M (3)]``. The stacked
    12n x 24 system is solved in the least-squares sense by a QR decomposition (hence the
    name). The rotation blocks of the affine solution are then projected onto SO(3) (SVD,
    det = +1) and, with the rotations fixed, the translations refitted by linear least
    squares on ``R_M t_X - t_Y = R_Y t_N - t_M``.
    """
    A_poses, B_poses = check_pairs(T_R_EF, T_K_CB)
    n = len(A_poses)
    A = np.zeros((12 * n, 24))
    b = np.zeros(12 * n)
    N_inv = geo.inv(B_poses)
    for i, (M, Ni) in enumerate(zip(A_poses, N_inv)):
        r = 12 * i
        A[r : r + 12, 0:12] = np.kron(Ni.T, M[:3, :3])
        A[r : r + 12, 12:24] = -np.eye(12)
        b[r + 9 : r + 12] = -M[:3, 3]
    Q, R = np.linalg.qr(A)
    diag = np.abs(np.diag(R))
    if diag.min() < 1e-10 * diag.max():
        raise CalibrationError("the QR24 system is rank-deficient: the poses do not constrain the calibration")
    w = solve_triangular(R, Q.T @ b)
    R_X = geo.project_to_so3(w[0:9].reshape(3, 3, order="F"))
    R_Y = geo.project_to_so3(w[12:21].reshape(3, 3, order="F"))
    t_X, t_Y = refit_translations(A_poses, B_poses, R_X, R_Y)
    return geo.make_T(R_Y, t_Y), geo.make_T(R_X, t_X)


def refit_translations(T_R_EF: np.ndarray, T_K_CB: np.ndarray, R_EF_CB: np.ndarray, R_R_K: np.ndarray):
    """Least-squares ``t_X`` (T_EF_CB) and ``t_Y`` (T_R_K) for fixed rotations:
    ``R_M t_X - t_Y = R_Y t_N - t_M`` for every pair."""
    n = len(T_R_EF)
    A = np.zeros((3 * n, 6))
    b = np.zeros(3 * n)
    for i, (M, N) in enumerate(zip(T_R_EF, T_K_CB)):
        A[3 * i : 3 * i + 3, :3] = M[:3, :3]
        A[3 * i : 3 * i + 3, 3:] = -np.eye(3)
        b[3 * i : 3 * i + 3] = R_R_K @ N[:3, 3] - M[:3, 3]
    sol, *_ = np.linalg.lstsq(A, b, rcond=None)
    return sol[:3], sol[3:]
