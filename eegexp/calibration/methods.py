"""Robot-world / hand-eye solvers side by side: QR24, QR24 + reprojection refinement, and
OpenCV's Shah and Li methods, all returning ``(T_R_K, T_EF_CB)`` (4x4, mm)."""

from __future__ import annotations

import cv2
import numpy as np
from scipy.optimize import least_squares

from ..core import geometry as geo
from ..core.camera import PinholeCamera
from .qr24 import CalibrationError, check_pairs, qr24
from .settings import METHODS


def opencv_robot_world(T_R_EF: np.ndarray, T_K_CB: np.ndarray, method: str) -> tuple[np.ndarray, np.ndarray]:
    """OpenCV's ``calibrateRobotWorldHandEye`` on our eye-to-hand set-up.

    OpenCV solves ``cTw wTb = cTg gTb`` for a camera on the gripper looking at a fixed
    world target. Ours (target on the flange, camera fixed) maps onto it by inverting both
    sides of ``T_R_EF T_EF_CB = T_R_K T_K_CB``: ``T_CB_K T_K_R = T_CB_EF T_EF_R``, i.e.
    c = CB, w = K, g = EF, b = R. Inputs world2cam = T_CB_K and base2gripper = T_EF_R;
    outputs base2world = T_K_R and gripper2cam = T_CB_EF.
    """
    A, B = check_pairs(T_R_EF, T_K_CB)
    T_CB_K = geo.inv(B)
    T_EF_R = geo.inv(A)
    flag = {"shah": cv2.CALIB_ROBOT_WORLD_HAND_EYE_SHAH, "li": cv2.CALIB_ROBOT_WORLD_HAND_EYE_LI}[method]
    R_b2w, t_b2w, R_g2c, t_g2c = cv2.calibrateRobotWorldHandEye(
        list(T_CB_K[:, :3, :3]), list(T_CB_K[:, :3, 3:4]), list(T_EF_R[:, :3, :3]), list(T_EF_R[:, :3, 3:4]),
        method=flag,
    )
    T_K_R = geo.make_T(np.asarray(R_b2w), np.asarray(t_b2w).ravel())
    T_CB_EF = geo.make_T(np.asarray(R_g2c), np.asarray(t_g2c).ravel())
    return geo.inv(T_K_R), geo.inv(T_CB_EF)


def refine_reprojection(
    T_R_K: np.ndarray, T_EF_CB: np.ndarray, T_R_EF: np.ndarray, corners_px: list[np.ndarray],
    corners_CB: np.ndarray, camera: PinholeCamera,
) -> tuple[np.ndarray, np.ndarray]:
    """Refine ``(T_R_K, T_EF_CB)`` by minimizing the board corners' reprojection error (px) over
    all frames, the corners predicted through the robot: ``inv(T_R_K) T_R_EF_i T_EF_CB``.

    Beyond the paper: QR24 weighs every pose pair's 12 equations alike, whatever the PnP
    uncertainty (depth along the optical axis is far less certain than the image position);
    the image residuals weigh each frame by what the camera actually measured.
    """
    T_R_EF = np.asarray(T_R_EF, dtype=float)
    obs = np.concatenate([np.asarray(c, dtype=float) for c in corners_px])

    def unpack(x):
        return geo.pose_to_T(x[:6]), geo.pose_to_T(x[6:])

    def residuals(x):
        T_RK, T_EFCB = unpack(x)
        T_K_CB = geo.inv(T_RK)[None] @ T_R_EF @ T_EFCB[None]
        p = geo.transform_points(T_K_CB, np.broadcast_to(corners_CB, (len(T_R_EF),) + corners_CB.shape))
        return (camera.project(p.reshape(-1, 3)) - obs).ravel()

    x0 = np.r_[geo.T_to_pose(T_R_K), geo.T_to_pose(T_EF_CB)]
    sol = least_squares(residuals, x0, method="lm", x_scale="jac")
    return unpack(sol.x)


def solve(method: str, T_R_EF: np.ndarray, T_K_CB: np.ndarray, corners_px: list[np.ndarray],
          corners_CB: np.ndarray, camera: PinholeCamera) -> tuple[np.ndarray, np.ndarray]:
    """``(T_R_K, T_EF_CB)`` by one of :data:`METHODS` from the solving pairs."""
    if method == "qr24":
        return qr24(T_R_EF, T_K_CB)
    if method == "qr24_refine":
        T_R_K, T_EF_CB = qr24(T_R_EF, T_K_CB)
        return refine_reprojection(T_R_K, T_EF_CB, T_R_EF, corners_px, corners_CB, camera)
    if method in ("shah", "li"):
        return opencv_robot_world(T_R_EF, T_K_CB, method)
    raise CalibrationError(f"unknown calibration method {method!r} (known: {list(METHODS)})")


def held_out_errors(T_R_K: np.ndarray, T_EF_CB: np.ndarray, T_R_EF: np.ndarray, T_K_CB: np.ndarray,
                    corners_px: list[np.ndarray] | None = None, corners_CB: np.ndarray | None = None,
                    camera: PinholeCamera | None = None) -> dict:
    """Errors of the board pose predicted through the robot, ``inv(T_R_K) T_R_EF T_EF_CB``,
    against the detected ``T_K_CB``: position (mm) and rotation (deg), per frame, and the
    predicted corners' distance to the detected ones (px) where corners are given."""
    pred = geo.inv(T_R_K)[None] @ np.asarray(T_R_EF) @ T_EF_CB[None]
    dt, dr = geo.pose_distance(pred, np.asarray(T_K_CB))
    out = {"position_mm": dt, "rotation_deg": dr}
    if corners_px is not None:
        p = geo.transform_points(pred, np.broadcast_to(corners_CB, (len(pred),) + corners_CB.shape))
        px = [np.linalg.norm(camera.project(pi) - ci, axis=1).mean() for pi, ci in zip(p, corners_px)]
        out["corner_px"] = np.asarray(px)
    return out
