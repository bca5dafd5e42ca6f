"""Each electrode's place on the phantom from many views, not one click.

The reference annotation is one click per electrode in one frame: its error (the click, the depth
under it, an electrode seen at a grazing angle) rides into every label. Here each electrode is
found again in many training frames in which it faces the camera: the light electrode's blob in
the registered color image near where the current estimate projects, its sub-pixel centroid, the
depth of the dome there; that point goes back through the frame's refined pose into the model
frame, and the views are combined robustly (median, then the mean of those near it). The click
only starts the estimate; two rounds re-predict from the last one.
"""

from __future__ import annotations

import numpy as np

from ..core import geometry as geo
from ..core.camera import RGBDCamera, register_color_to_depth
from .registration import crop_window
from .settings import ViewSettings


def facing_cos(T_EF_K: np.ndarray, electrodes_EF: np.ndarray, normals_EF: np.ndarray) -> np.ndarray:
    """(F, N): the cosine between each electrode's normal and the line of sight to it in each frame of
    ``T_EF_K`` (F, 4, 4); -1 where it is undefined."""
    T_K_EF = geo.inv(np.asarray(T_EF_K))
    p = np.einsum("fij,nj->fni", T_K_EF[:, :3, :3], electrodes_EF) + T_K_EF[:, None, :3, 3]
    n = np.einsum("fij,nj->fni", T_K_EF[:, :3, :3], normals_EF)
    cos = np.sum(n * -p, axis=-1) / np.linalg.norm(p, axis=-1)
    return np.where(np.isfinite(cos), cos, -1.0)


def view_min_cos(cos: np.ndarray, s: ViewSettings) -> np.ndarray:
    """(N,): how face-on a view of each electrode must be (``cos`` (F, N) from :func:`facing_cos`):
    ``min_cos``, and ``fallback_min_cos`` (where that is set) for an electrode fewer than ``min_views``
    frames face so, so that a lateral electrode the session's poses never face squarely is still found
    in its least grazing views (its ``per_electrode`` most face-on ones, as every electrode)."""
    out = np.full(cos.shape[1], float(s.min_cos))
    if s.fallback_min_cos is not None:
        out[np.sum(cos >= s.min_cos, axis=0) < s.min_views] = min(float(s.fallback_min_cos), float(s.min_cos))
    return out


def select_views(T_EF_K: np.ndarray, electrodes_EF: np.ndarray, normals_EF: np.ndarray,
                 s: ViewSettings) -> tuple[np.ndarray, np.ndarray]:
    """The frames (indices into ``T_EF_K`` (F, 4, 4), sorted) in which some electrode faces the camera
    best: each electrode's ``per_electrode`` most face-on frames (by the predicted cosine between its
    normal and the line of sight, at least :func:`view_min_cos`'s), together; and those thresholds (N,),
    for :func:`estimate_electrodes`."""
    cos = facing_cos(T_EF_K, electrodes_EF, normals_EF)  # (F, N)
    least = view_min_cos(cos, s)
    pick: set[int] = set()
    for i in range(cos.shape[1]):
        order = np.argsort(-cos[:, i], kind="stable")[: int(s.per_electrode)]
        pick.update(int(j) for j in order if cos[j, i] >= least[i])
    return np.array(sorted(pick), dtype=int), least


def light_pixels(rgb: np.ndarray, min_whiteness: float) -> np.ndarray:
    """(h, w) bool: the pixels of a colour image (h, w, 3; any channel order) that are lit and near-grey, as the
    electrodes are (min over max channel at least ``min_whiteness``; the cap is blue, skin warm)."""
    c = np.asarray(rgb, dtype=float)
    mx, mn = c.max(-1), c.min(-1)
    return (mx > 30) & (mn >= min_whiteness * mx)


def detect(reg_rgb: np.ndarray, points_K: np.ndarray, predicted_K: np.ndarray, s: ViewSettings,
           camera: RGBDCamera, uv0: tuple[int, int]) -> np.ndarray | None:
    """One electrode in one frame: the 3D point (K, mm) at the sub-pixel centroid of its blob, or None.

    ``reg_rgb`` (h, w, 3) the registered color of a window whose top-left pixel is ``uv0``,
    ``points_K`` (h, w, 3) its cloud (NaN: no depth). The blobs: 8-connected light pixels
    (:func:`light_pixels`, ``min_whiteness``) with depth, within twice ``search_mm`` of the prediction; the electrode's is the largest of
    those with a pixel within ``search_mm`` of it, whole. A blob cut at ``search_mm`` would pull its
    centroid toward the prediction, and an electrode whose estimate is as far off as its click (a
    lateral one, clicked askew) would show too few pixels inside to be found at all."""
    import cv2

    d2 = np.sum((points_K - predicted_K) ** 2, axis=-1)  # NaN where there is no depth
    near, around = d2 < s.search_mm**2, d2 < (2.0 * s.search_mm) ** 2  # False where NaN
    mask = (around & light_pixels(reg_rgb, s.min_whiteness)).astype(np.uint8)
    n, lab, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if n <= 1:
        return None
    touching = np.unique(lab[near & (lab > 0)])
    if not len(touching):
        return None
    k = int(touching[np.argmax(stats[touching, cv2.CC_STAT_AREA])])
    if stats[k, cv2.CC_STAT_AREA] < s.min_pixels:
        return None
    return blob_point(points_K, *np.nonzero(lab == k), camera, uv0)


def blob_point(points_K: np.ndarray, vs: np.ndarray, us: np.ndarray, camera: RGBDCamera,
               uv0: tuple[int, int]) -> np.ndarray:
    """The 3D point (K, mm) of a blob (its pixels ``vs``, ``us`` in a window whose top-left pixel is ``uv0``,
    whose cloud is ``points_K``): its sub-pixel centroid at the dome's depth there, the median of the blob's
    pixels within a pixel of it (the nearest one if none)."""
    uc, vc = us.mean(), vs.mean()
    d2 = (us - uc) ** 2 + (vs - vc) ** 2
    close = d2 <= 1.0 if np.any(d2 <= 1.0) else d2 == d2.min()
    z = float(np.median(points_K[vs[close], us[close], 2]))
    return camera.depth.backproject_pixels(np.array([uc + uv0[0], vc + uv0[1]]), z)


def estimate_electrodes(frames_data, T_EF_K: np.ndarray, electrodes_EF: np.ndarray, normals_EF: np.ndarray,
                        camera: RGBDCamera, radius_mm: float, s: ViewSettings,
                        min_cos: np.ndarray | None = None) -> dict:
    """Electrode positions (N, 3) in the model frame from many views.

    ``frames_data``: a callable ``j -> (depth, color)`` for the frames of ``T_EF_K`` (F, 4, 4), their
    refined poses; ``electrodes_EF`` (N, 3) the click's estimate, ``normals_EF`` (N, 3) its normals;
    ``min_cos`` (N,) how face-on each electrode's views must be (:func:`view_min_cos`; None: ``s.min_cos``).
    Returns ``points_EF`` (N, 3; the click's where fewer than ``min_views`` views agree), ``n_views``
    (N,), ``spread_mm`` (N,: the inliers' RMS distance from their mean), ``moved_mm`` (N,: from the
    click), ``views`` (F, N, 3) every detection (NaN: none)."""
    est = np.asarray(electrodes_EF, dtype=float).copy()
    n_el = len(est)
    F = len(T_EF_K)
    cache: dict[int, tuple] = {}
    dets = np.full((F, n_el, 3), np.nan)
    least = np.full(n_el, float(s.min_cos)) if min_cos is None else np.asarray(min_cos, dtype=float)
    for _ in range(max(1, int(s.rounds))):
        dets[:] = np.nan
        for j in range(F):
            T_K_EF = geo.inv(T_EF_K[j])
            p_K = geo.transform_points(T_K_EF, est)
            n_K = normals_EF @ T_K_EF[:3, :3].T
            cos = np.sum(n_K * -p_K, axis=1) / np.linalg.norm(p_K, axis=1)
            want = np.flatnonzero(np.isfinite(cos) & (cos >= least))
            if not len(want):
                continue
            if j not in cache:
                depth, color = frames_data(j)
                center = geo.transform_points(T_K_EF, electrodes_EF).mean(0)
                win = crop_window(camera.depth, center, radius_mm)
                if win is None:
                    cache[j] = None
                    continue
                z = np.asarray(depth, dtype=float)[win]
                pts = camera.depth.pixel_rays[win] * np.where(z > 0, z, np.nan)[..., None]
                rgb = register_color_to_depth(color, depth, camera, window=win)[..., ::-1]  # BGR -> RGB
                cache[j] = (pts, rgb, (win[1].start, win[0].start))
            if cache[j] is None:
                continue
            pts, rgb, uv0 = cache[j]
            for i in want:
                p = detect(rgb, pts, p_K[i], s, camera, uv0)
                if p is not None:
                    dets[j, i] = geo.transform_points(T_EF_K[j], p)
        est = _combine(dets, est, s)[0]
    est, n_views, spread = _combine(dets, np.asarray(electrodes_EF, dtype=float), s)
    return {"points_EF": est, "n_views": n_views, "spread_mm": spread,
            "moved_mm": np.linalg.norm(est - electrodes_EF, axis=1), "views": dets}


def _combine(dets: np.ndarray, fallback: np.ndarray, s: ViewSettings) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per electrode: the coordinate-wise median of its views, then the mean of those within
    ``inlier_mm`` of it; the fallback where fewer than ``min_views`` views are inliers."""
    n_el = dets.shape[1]
    out, n_views, spread = fallback.copy(), np.zeros(n_el, dtype=int), np.full(n_el, np.nan)
    for i in range(n_el):
        v = dets[:, i][np.isfinite(dets[:, i]).all(1)]
        if len(v) < s.min_views:
            continue
        med = np.median(v, axis=0)
        inl = v[np.linalg.norm(v - med, axis=1) <= s.inlier_mm]
        if len(inl) < s.min_views:
            continue
        out[i] = inl.mean(0)
        n_views[i] = len(inl)
        spread[i] = float(np.sqrt(np.mean(np.sum((inl - out[i]) ** 2, axis=1))))
    return out, n_views, spread


def snap_to_domes(model_points: np.ndarray, estimates_EF: np.ndarray, normals_EF: np.ndarray, dome_radius_mm: float,
                  dome_height_mm: float | None = None, search_mm: float = 4.0) -> tuple[np.ndarray, np.ndarray]:
    """Each estimate moved to the apex of the electrode's dome on a fused surface (N, 3), EF.

    The color blob's centroid comes through the color-to-depth registration, whose error (the
    factory T_K_C) shifts it; the surface has no such error. Around the estimate, a quadric height field
    fitted to the scalp in a ring outside the dome (over the ring's own plane, on the side of the
    estimate's normal in ``normals_EF`` (N, 3)) is the base surface: the points above it are the dome,
    and their height-weighted centroid its axis (a symmetric dome: unbiased), along the base's normal
    there; the apex is where the axis leaves the surface. A fusion rounds the dome off (measured ~1 mm low
    on a 3 mm dome), so where the cap's ``dome_height_mm`` is known the apex is that far above the base
    surface on the axis. A sphere would not do for the base: fitted algebraically to a ring 8-17 mm wide,
    it comes out 37-64 mm in radius on a head whose scalp curves at 60-150 mm there, bulges 0.6 mm above
    it under the dome, and where the fused scalp is rough (a lateral electrode, fused from grazing views)
    shrinks to the ring's size and leaves no point above it. Repeated from the point found (the estimate
    may be off by ``search_mm``). Returns the apexes and the dome heights measured (NaN: no dome found;
    the estimate kept)."""
    P = np.asarray(model_points, dtype=float)
    out = np.asarray(estimates_EF, dtype=float).copy()
    heights = np.full(len(out), np.nan)
    r_in, r_out = dome_radius_mm + 2.0, 2.5 * dome_radius_mm + 2.0
    for i in range(len(out)):
        c = out[i].copy()
        ok = False
        for _ in range(3):
            d = np.linalg.norm(P - c, axis=1)
            ring = P[(d > r_in) & (d < r_out)]
            if len(ring) < 20:
                break
            near = P[d < dome_radius_mm + search_mm]
            base = _Quadric(ring, c, _plane_normal(ring, normals_EF[i]))
            h = base.height(near)
            if not np.any(h > 0):
                break
            keep = h > 0.3 * h.max()
            if keep.sum() < 5:
                break
            axis_pt = (near[keep] * h[keep, None]).sum(0) / h[keep].sum()
            n = base.normal_at(axis_pt)
            # where the axis leaves the surface: the points near the axis line, the farthest out along it
            rel = near - axis_pt
            along = rel @ n
            off = np.linalg.norm(rel - along[:, None] * n, axis=1)
            sel = off < 1.5
            if not np.any(sel):
                break
            top = float(np.mean(along[sel][np.argsort(-along[sel])[:3]]))
            scalp = _height_at(ring, axis_pt, n)
            heights[i] = top - scalp
            c = axis_pt + (top if dome_height_mm is None else scalp + float(dome_height_mm)) * n
            ok = True
        if ok:
            out[i] = c
    return out, heights


def scalp_normals(model_points: np.ndarray, points_EF: np.ndarray, normals_EF: np.ndarray,
                  dome_radius_mm: float, ring_mm: float = 20.0) -> np.ndarray:
    """The scalp's normal (N, 3) under each electrode of ``points_EF`` (N, 3) on a fused surface: a sphere
    fitted to the surface in a ring around it, outside its dome (``dome_radius_mm`` + 2 mm) and within
    ``ring_mm``; the direction from the sphere's centre, on the side of ``normals_EF``. A click's own normal
    comes from the depth around one pixel of one frame, and at a lateral electrode seen askew it is off
    by as much as 30 degrees, so that the views it predicts to face the electrode do not. Where the ring
    holds fewer than 20 points or the sphere is smaller than the ring, ``normals_EF``'s is kept."""
    P = np.asarray(model_points, dtype=float)
    out = np.asarray(normals_EF, dtype=float).copy()
    for i, c in enumerate(np.asarray(points_EF, dtype=float)):
        d = np.linalg.norm(P - c, axis=1)
        ring = P[(d > dome_radius_mm + 2.0) & (d < ring_mm)]
        if len(ring) < 20:
            continue
        center, radius = _fit_sphere(ring)
        n = c - center
        if not np.isfinite(radius) or radius < ring_mm or np.linalg.norm(n) == 0:
            continue
        n /= np.linalg.norm(n)
        out[i] = n if n @ out[i] >= 0 else -n
    return out


def _height_at(points: np.ndarray, origin: np.ndarray, normal: np.ndarray) -> float:
    """The height along ``normal`` at ``origin`` of a surface sampled by ``points`` around it (:class:`_Quadric`)."""
    return float(_Quadric(points, origin, normal).coef[0])


def _plane_normal(points: np.ndarray, side: np.ndarray) -> np.ndarray:
    """The normal of the plane that fits ``points`` (M, 3) best, on the side of ``side``."""
    n = np.linalg.svd(points - points.mean(0), full_matrices=False)[2][2]
    return n if n @ side >= 0 else -n


class _Quadric:
    """A quadric height field ``w = f(u, v)`` over the plane through ``origin`` normal to ``normal``, fitted to
    ``points`` (M, 3) by least squares (linear in its six coefficients, so noise along the normal leaves it
    unbiased), then again without the points more than three robust deviations off it (a fused surface's
    stray layer or pit)."""

    def __init__(self, points: np.ndarray, origin: np.ndarray, normal: np.ndarray):
        a = np.array([1.0, 0.0, 0.0]) if abs(normal[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        x = np.cross(normal, a)
        x /= np.linalg.norm(x)
        self.origin, self.axes = np.asarray(origin, dtype=float), np.stack([x, np.cross(normal, x), normal])
        u, v, w = self._local(points)
        A = self._terms(u, v)
        self.coef = np.linalg.lstsq(A, w, rcond=None)[0]
        res = w - A @ self.coef
        fit = np.abs(res - np.median(res)) <= 3.0 * 1.4826 * np.median(np.abs(res - np.median(res))) + 1e-9
        if 6 <= fit.sum() < len(w):
            self.coef = np.linalg.lstsq(A[fit], w[fit], rcond=None)[0]

    def _local(self, points: np.ndarray) -> np.ndarray:
        return ((np.asarray(points, dtype=float) - self.origin) @ self.axes.T).T

    @staticmethod
    def _terms(u, v) -> np.ndarray:
        return np.stack([np.ones_like(u), u, v, u * u, u * v, v * v], axis=-1)

    def height(self, points: np.ndarray) -> np.ndarray:
        """(M,): each point's height above the surface, along the plane's normal."""
        u, v, w = self._local(points)
        return w - self._terms(u, v) @ self.coef

    def normal_at(self, point: np.ndarray) -> np.ndarray:
        """The surface's unit normal under ``point`` (3,), on the plane normal's side."""
        u, v, _ = self._local(np.asarray(point, dtype=float)[None])
        c = self.coef
        g = np.array([-(c[1] + 2 * c[3] * u[0] + c[4] * v[0]), -(c[2] + c[4] * u[0] + 2 * c[5] * v[0]), 1.0])
        n = g @ self.axes
        return n / np.linalg.norm(n)


def _fit_sphere(p: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares sphere through points (M, 3): centre, radius."""
    A = np.c_[2.0 * p, np.ones(len(p))]
    b = np.sum(p**2, axis=1)
    x = np.linalg.lstsq(A, b, rcond=None)[0]
    return x[:3], float(np.sqrt(x[3] + x[:3] @ x[:3]))
