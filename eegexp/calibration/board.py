"""Checkerboard poses from registered color frames: corner detection and PnP in the depth frame K."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..core import geometry as geo
from ..core.camera import PinholeCamera


def board_corners(inner_corners: tuple[int, int], square_mm: float) -> np.ndarray:
    """Inner corners (cols*rows, 3) in the board frame CB, in OpenCV's order (row by row), mm."""
    cols, rows = int(inner_corners[0]), int(inner_corners[1])
    jj, ii = np.mgrid[0:rows, 0:cols]
    return np.c_[ii.ravel() * square_mm, jj.ravel() * square_mm, np.zeros(rows * cols)].astype(float)


def _sample(gray: np.ndarray, p: np.ndarray) -> float:
    u, v = int(round(p[0])), int(round(p[1]))
    patch = gray[max(v - 1, 0) : v + 2, max(u - 1, 0) : u + 2]
    return float(np.median(patch)) if patch.size else np.nan


_SB_FLAGS = (
    cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY,
    cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_ACCURACY,
    cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_EXHAUSTIVE,
    cv2.CALIB_CB_NORMALIZE_IMAGE,
)


def detect_corners(image_rgb: np.ndarray, inner_corners: tuple[int, int]) -> np.ndarray | None:
    """Sub-pixel inner corners (N, 2) of the board in an RGB image, or None if not found.

    ``cv2.findChessboardCornersSB`` finds the corners, ``cv2.cornerSubPix`` refines them; the order may
    start at either end of the board, so it is fixed here by the board's colors: the square
    diagonally outside corner 0 is black (the layout of :func:`board_corners` and the
    simulator's board), which only an asymmetric board (one odd, one even count) decides.
    """
    cols, rows = int(inner_corners[0]), int(inner_corners[1])
    gray = cv2.cvtColor(image_rgb, cv2.COLOR_RGB2GRAY) if image_rgb.ndim == 3 else image_rgb
    # the detector's options do not nest: a board one set misses, a plainer set may find
    for flags in _SB_FLAGS:
        found, corners = cv2.findChessboardCornersSB(gray, (cols, rows), flags=flags)
        if found and corners is not None:
            break
    else:
        return None
    c = np.asarray(corners, dtype=np.float32).reshape(-1, 1, 2)  # OpenCV 5 gives (N, 2); 4.x (N, 1, 2)
    if len(c) != cols * rows:
        return None
    # the SB detector leaves ~0.2 px where board edges run along the pixel grid; refine on the gradients
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 50, 1e-4)
    c = cv2.cornerSubPix(gray, c, (3, 3), (-1, -1), crit).reshape(-1, 2).astype(float)
    for _ in range(2):
        dx, dy = c[1] - c[0], c[cols] - c[0]
        outer = _sample(gray, c[0] - 0.5 * dx - 0.5 * dy)  # square (0, 0): black
        beside = _sample(gray, c[0] + 0.5 * dx - 0.5 * dy)  # square (1, 0): white
        if outer < beside:
            return c
        c = c[::-1].copy()
    return None


@dataclass
class BoardPose:
    T_K_CB: np.ndarray
    corners: np.ndarray  # detected (N, 2), px
    reprojection_px: float  # RMS


def board_pose(corners_px: np.ndarray, corners_CB: np.ndarray, camera: PinholeCamera) -> BoardPose:
    """``T_K_CB`` from detected corners (PnP with the depth camera's intrinsics and distortion)."""
    img = np.ascontiguousarray(corners_px, dtype=np.float64)
    obj = np.ascontiguousarray(corners_CB, dtype=np.float64)
    ok, rvec, tvec = cv2.solvePnP(obj, img, camera.K, camera.dist_coeffs, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        raise ValueError("solvePnP failed")
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, camera.K, camera.dist_coeffs, rvec, tvec)
    T = geo.make_T(geo.rotvec_to_matrix(rvec.ravel()), tvec.ravel())
    proj = camera.project(geo.transform_points(T, obj))
    rms = float(np.sqrt(np.mean(np.sum((proj - img) ** 2, axis=1))))
    return BoardPose(T, img, rms)
