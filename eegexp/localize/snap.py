"""The network's electrodes put where the frame shows them: each frame's light electrode domes found in
its registered colour (the blobs :mod:`eegexp.labels.views` finds one at a time, here all in the head's
crop at once), and the network's constellation matched to them."""

from __future__ import annotations

import numpy as np

from ..core import geometry as geo
from ..core.camera import RGBDCamera, register_color_to_depth
from ..labels.registration import crop_window
from ..labels.views import blob_point, light_pixels


def light_blobs(depth_mm: np.ndarray, color: np.ndarray, camera: RGBDCamera, center_K: np.ndarray, radius_mm: float,
                min_whiteness: float, min_pixels: int, max_pixels: int) -> np.ndarray:
    """The 3D points (M, 3; K, mm) of the light, near-grey blobs within the sphere
    (:func:`eegexp.labels.views.blob_point`)."""
    import cv2

    win = crop_window(camera.depth, center_K, radius_mm)
    if win is None:
        return np.zeros((0, 3))
    z = np.asarray(depth_mm, dtype=float)[win]
    pts = camera.depth.pixel_rays[win] * np.where(z > 0, z, np.nan)[..., None]
    rgb = register_color_to_depth(color, depth_mm, camera, window=win)
    inside = np.sum((pts - center_K) ** 2, axis=-1) < radius_mm**2  # False where no depth
    mask = (inside & light_pixels(rgb, min_whiteness)).astype(np.uint8)
    n, lab, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    out = [blob_point(pts, *np.nonzero(lab == k), camera, (win[1].start, win[0].start)) for k in range(1, n)
           if min_pixels <= stats[k, cv2.CC_STAT_AREA] <= max_pixels]
    return np.array(out).reshape(-1, 3)


def match_constellation(pred: np.ndarray, blobs: np.ndarray, max_mm: float, rounds: int = 4
                        ) -> tuple[np.ndarray, np.ndarray | None]:
    """Each predicted point (N, 3) matched to a blob (M, 3): the predictions moved rigidly onto the blobs and
    matched one to one (the assignment of least total distance), again from the new fit, ``rounds`` times;
    a prediction whose blob is farther than ``max_mm`` from it once fitted gets none. Returns the matched
    blobs (N, 3), NaN where none, and the fit (4, 4) that moves the predictions onto them (None: no match)."""
    from scipy.optimize import linear_sum_assignment

    out = np.full(pred.shape, np.nan)
    have = np.isfinite(pred).all(1)
    if len(blobs) < 3 or have.sum() < 3:
        return out, None
    P = pred[have]
    T = np.eye(4)
    for r in range(rounds):
        moved = geo.transform_points(T, P)
        d = np.linalg.norm(moved[:, None] - blobs[None], axis=-1)
        gate = (2.0 if r == 0 else 1.0) * max_mm  # the first match: before any fit, the network's own offset
        i, j = linear_sum_assignment(np.where(d <= gate, d, 1e6))
        ok = d[i, j] <= gate
        i, j = i[ok], j[ok]
        if len(i) < 3:
            return out, None
        T = geo.rigid_fit(P[i], blobs[j])
    moved = geo.transform_points(T, P)
    d = np.linalg.norm(moved[:, None] - blobs[None], axis=-1)
    i, j = linear_sum_assignment(np.where(d <= max_mm, d, 1e6))
    ok = d[i, j] <= max_mm
    idx = np.flatnonzero(have)
    out[idx[i[ok]]] = blobs[j[ok]]
    return out, T


def frame_blobs(depth_mm: np.ndarray, color: np.ndarray, camera: RGBDCamera, points_K: np.ndarray, margin_mm: float,
                min_whiteness: float, min_pixels: int, max_pixels: int) -> np.ndarray | None:
    """A frame's light blobs (:func:`light_blobs`) within ``margin_mm`` of its predicted electrodes
    (N, 3; K of the frame), the ones :func:`snap_session` matches them to; None where fewer than 3 are
    predicted."""
    from ..labels.registration import bounding_sphere

    fin = np.isfinite(points_K).all(1)
    if fin.sum() < 3:
        return None
    c, r = bounding_sphere(points_K[fin], margin_mm)
    return light_blobs(depth_mm, color, camera, c, r, min_whiteness, min_pixels, max_pixels)


def snap_session(session, points_K: np.ndarray, riders_K: np.ndarray, max_mm: float, margin_mm: float,
                 min_whiteness: float, min_pixels: int, max_pixels: int, blobs: list | None = None
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Every frame's predicted electrodes (F, N, 3; K of the frame) matched to the electrode domes it shows
    (:func:`frame_blobs`, :func:`match_constellation`; NaN where none matched), and the points that ride
    with them (F, R, 3: the fiducials the network placed with the same error) moved by the frame's fit (NaN
    where the frame had none). ``session``: a :class:`eegexp.core.data.SessionFrames`; ``blobs``: each
    frame's :func:`frame_blobs` of these points, found already while its images were read (else read here)."""
    out = np.full(points_K.shape, np.nan)
    riders = np.full(riders_K.shape, np.nan)
    for j, f in enumerate(session.frames):
        p = points_K[j]
        if blobs is not None:
            found = blobs[j]
        elif np.isfinite(p).all(1).sum() >= 3:
            found = frame_blobs(session.load_depth(int(f)), session.load_color(int(f)), session.camera, p, margin_mm,
                                min_whiteness, min_pixels, max_pixels)
        else:
            found = None
        if found is None:
            continue
        out[j], T = match_constellation(p, found, max_mm)
        if T is not None:
            riders[j] = geo.transform_points(T, riders_K[j])
    return out, riders
