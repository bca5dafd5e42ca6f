"""How far the depth camera's depth reads from the checkerboard's place as the colour shows it: an RGB-D
camera's depth offset, measured on the calibration frames.

The board's pose from PnP (:mod:`.board`) gives its plane in K; each depth pixel inside the board's inner
corners is compared with that plane along the pixel's ray. A constant offset (a time-of-flight or
structured-light camera's) is the median of those differences over the frames. PnP's own distance error
limits it: the board's scale in pixels sets its distance, so a 0.1 % error in scale is a millimetre at a
metre, in every pixel of that frame alike. So the frames' medians scatter by that error, and their mean is
good to about that error over the square root of the frames.

The calibrate stage measures it (``handeye.json``'s ``depth``); where ``labels.depth_offset`` is set, the
label stages and localize read their sessions through :func:`with_depth_offset`, which takes it out.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from ..core.camera import PinholeCamera
from ..core.data import SessionFrames


def board_residuals(depth_mm: np.ndarray, T_K_CB: np.ndarray, camera: PinholeCamera, inner_corners: tuple[int, int],
                    square_mm: float, erode_px: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Measured minus expected depth (mm) at every depth pixel inside the board's inner corners, and the
    expected depth there: the board's plane ``T_K_CB`` met by each pixel's ray. ``erode_px``: pixels kept
    off the region's edge (mixed depth at the board's border, the pose's own error there)."""
    cols, rows = int(inner_corners[0]), int(inner_corners[1])
    w, h = (cols - 1) * square_mm, (rows - 1) * square_mm
    quad_CB = np.array([[0.0, 0.0, 0.0], [w, 0.0, 0.0], [w, h, 0.0], [0.0, h, 0.0]])
    quad_K = quad_CB @ T_K_CB[:3, :3].T + T_K_CB[:3, 3]
    uv = camera.project(quad_K)
    mask = np.zeros(camera.shape, np.uint8)
    if not np.isfinite(uv).all():
        return np.empty(0), np.empty(0)
    cv2.fillConvexPoly(mask, np.round(uv).astype(np.int32), 1)
    if erode_px > 0:
        mask = cv2.erode(mask, np.ones((2 * erode_px + 1, 2 * erode_px + 1), np.uint8))
    depth = np.asarray(depth_mm, dtype=float)
    inside = mask.astype(bool) & (depth > 0)
    rays = camera.pixel_rays[inside]
    n, t = T_K_CB[:3, 2], T_K_CB[:3, 3]
    expected = float(n @ t) / (rays @ n)  # z of the ray (x, y, 1) scaled onto the plane n . p = n . t
    return depth[inside] - expected, expected


def frame_offset(depth_mm: np.ndarray, T_K_CB: np.ndarray, camera: PinholeCamera, inner_corners: tuple[int, int],
                 square_mm: float, min_pixels: int = 200) -> tuple[float, int]:
    """One frame's median of measured minus expected depth over its board (:func:`board_residuals`) and
    how many pixels it is of; NaN where fewer than ``min_pixels``."""
    r, _ = board_residuals(depth_mm, T_K_CB, camera, inner_corners, square_mm)
    return (float(np.median(r)) if len(r) >= min_pixels else float("nan")), int(len(r))


@dataclass
class DepthOffset:
    """The depth's offset over a session's boards (mm): per frame the median difference and its pixels;
    the offset is the mean of the frames' medians, ``stderr`` its standard error (their spread over the
    square root of the frames)."""

    frames: np.ndarray
    medians_mm: np.ndarray
    pixels: np.ndarray
    distance_mm: np.ndarray | None = None  # each frame's median expected depth

    @property
    def offset_mm(self) -> float:
        return float(np.mean(self.medians_mm))

    @property
    def stderr_mm(self) -> float:
        n = len(self.medians_mm)
        return float(np.std(self.medians_mm, ddof=1) / np.sqrt(n)) if n > 1 else float("nan")


def depth_offset(frames, depths, poses_T_K_CB, camera: PinholeCamera, inner_corners: tuple[int, int],
                 square_mm: float, min_pixels: int = 200) -> DepthOffset:
    """The depth offset over frames (their ids, depth images and board poses in K); a frame with fewer
    than ``min_pixels`` depth pixels on its board is left out. ValueError where none is left."""
    kept, med, npx, dist = [], [], [], []
    for f, depth, T in zip(frames, depths, poses_T_K_CB):
        r, z = board_residuals(depth, np.asarray(T, dtype=float), camera, inner_corners, square_mm)
        if len(r) >= min_pixels:
            kept.append(int(f))
            med.append(float(np.median(r)))
            npx.append(len(r))
            dist.append(float(np.median(z)))
    if not kept:
        raise ValueError(f"no frame shows the board in at least {min_pixels} depth pixels")
    return DepthOffset(np.array(kept), np.array(med), np.array(npx), np.array(dist))


@dataclass(frozen=True)
class OffsetDepth:
    """A session's depth reader (``SessionFrames.load_depth``) with a constant offset taken out: each frame's
    depth in mm as float32 (the captured images are whole millimetres; the offset is not), 0 where there
    is no measurement. Picklable, as the reader it wraps, for worker processes."""

    depth_of: Callable[[int], np.ndarray]
    offset_mm: float

    def __call__(self, frame: int) -> np.ndarray:
        d = np.asarray(self.depth_of(frame), dtype=np.float32)
        z = d - np.float32(self.offset_mm)
        return np.where((d > 0) & (z > 0), z, np.float32(0.0))


def with_depth_offset(session: SessionFrames, offset_mm: float | None) -> SessionFrames:
    """``session`` whose depth reads ``offset_mm`` less (None or 0: the session as it is)."""
    if not offset_mm:
        return session
    return dataclasses.replace(session, load_depth=OffsetDepth(session.load_depth, float(offset_mm)))
