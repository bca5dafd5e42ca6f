"""Many views of each electrode, one position: a robust fusion and how sure it is.

A view is one frame's prediction of the electrode carried into the model frame by that frame's
registration. Per electrode: the median of its views, then the views within ``inlier_k`` robust standard
deviations of it (1.4826 times the median distance, per axis; at least ``inlier_min_mm``) kept, and their
mean. What a position's uncertainty says: ``spread_mm``, the kept views' RMS distance from it;
``ci95_mm``, the radius of the 95 % confidence ball of their mean, were the views independent and
isotropic (they are not quite: the same network sees similar frames alike, so read it as a lower bound);
``n_views`` kept and ``n_rejected``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core import geometry as geo
from ..core.camera import PinholeCamera

CHI2_3_95 = 7.814727903251178  # the 95 % quantile of chi-squared, 3 degrees of freedom


@dataclass(frozen=True)
class Fused:
    """Per electrode (N): the fused position (mm, M; NaN: no view) and its uncertainty; per view (F, N)
    whether it was kept."""

    points: np.ndarray
    n_views: np.ndarray
    n_rejected: np.ndarray
    spread_mm: np.ndarray
    ci95_mm: np.ndarray
    kept: np.ndarray


def fuse_views(views: np.ndarray, inlier_k: float, inlier_min_mm: float) -> Fused:
    """Fuse ``views`` (F, N, 3), NaN where a frame gives no view of an electrode."""
    F, N, _ = views.shape
    points = np.full((N, 3), np.nan)
    n_views, n_rej = np.zeros(N, int), np.zeros(N, int)
    spread, ci = np.full(N, np.nan), np.full(N, np.nan)
    kept = np.zeros((F, N), bool)
    for i in range(N):
        have = np.flatnonzero(np.isfinite(views[:, i]).all(1))
        if not len(have):
            continue
        v = views[have, i]
        med = np.median(v, axis=0)
        d = np.linalg.norm(v - med, axis=1)
        sigma = 1.4826 * np.median(d) / np.sqrt(3.0)  # per axis, from the median distance (chi with 3 d.o.f.)
        cut = max(float(inlier_k) * sigma * np.sqrt(3.0), float(inlier_min_mm))
        ok = d <= cut
        points[i] = v[ok].mean(0)
        kept[have[ok], i] = True
        n_views[i], n_rej[i] = int(ok.sum()), int((~ok).sum())
        rms = float(np.sqrt(np.mean(np.sum((v[ok] - points[i]) ** 2, axis=1))))
        spread[i] = rms
        ci[i] = np.sqrt(CHI2_3_95) * (rms / np.sqrt(3.0)) / np.sqrt(n_views[i]) if n_views[i] > 1 else np.nan
    return Fused(points, n_views, n_rej, spread, ci, kept)


def on_surface(points_K: np.ndarray, depth_mm: np.ndarray, camera: PinholeCamera, tolerance_mm: float) -> np.ndarray:
    """Which predicted points (N, 3; K of the frame) the frame saw: in the image, with a depth measured at their
    pixel within ``tolerance_mm`` of their own (an electrode behind the head, or under an occluder, has not)."""
    p = np.asarray(points_K, dtype=float)
    out = np.zeros(len(p), bool)
    fin = np.isfinite(p).all(1) & (p[:, 2] > 0) if len(p) else np.zeros(0, bool)
    if not fin.any():
        return out
    uv = np.rint(camera.project(p[fin])).astype(int)
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < camera.width) & (uv[:, 1] >= 0) & (uv[:, 1] < camera.height)
    z = np.zeros(len(uv))
    z[inside] = np.asarray(depth_mm, dtype=float)[uv[inside, 1], uv[inside, 0]]
    out[np.flatnonzero(fin)] = inside & (z > 0) & (np.abs(z - p[fin, 2]) <= tolerance_mm)
    return out


def to_model_frame(points_K: np.ndarray, T_M_K: np.ndarray, use: np.ndarray) -> np.ndarray:
    """Each frame's points (F, N, 3) in M by its pose (F, 4, 4); NaN where ``use`` (F, N) is False."""
    out = np.einsum("fij,fnj->fni", T_M_K[:, :3, :3], np.nan_to_num(points_K)) + T_M_K[:, None, :3, 3]
    out[~use] = np.nan
    return out


def rigid_residuals(estimate: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Per point, the distance left once ``estimate`` (N, 3) is aligned rigidly to ``truth``: the shape's
    error, apart from the frame's."""
    fin = np.isfinite(estimate).all(1) & np.isfinite(truth).all(1)
    out = np.full(len(estimate), np.nan)
    T = geo.rigid_fit(estimate[fin], truth[fin])
    out[fin] = np.linalg.norm(geo.transform_points(T, estimate[fin]) - truth[fin], axis=1)
    return out


def fiducial_errors(electrodes_M: np.ndarray, true_M: np.ndarray, fiducials_M: dict[str, np.ndarray],
                    true_fiducials_M: dict[str, np.ndarray], T_frame_M: np.ndarray, T_true: np.ndarray,
                    head: bool = True) -> dict:
    """A montage's fiducials and head frame against the truth, all in M: ``fiducials`` (name: distance, mm),
    ``head_frame`` (``T_frame_M``, M into the montage's frame, against ``T_true``'s: rotation_deg, offset_mm of
    their origins); with ``head`` (the frame is the fiducials' head frame), the same once the montage's electrodes
    (``electrodes_M``, N x 3; NaN: none) are aligned rigidly to theirs (``true_M``): ``fiducials_to_electrodes``
    and ``head_frame_to_electrodes``.

    The registrations of a session share an error: the whole montage, fiducials and electrodes alike, stands
    that far off in M, and the head frame, built from the montage's own fiducials, cancels it. What the head
    coordinates carry is the fiducials' error against the electrodes, the aligned figures."""
    def frame(T: np.ndarray) -> dict:
        return {"rotation_deg": float(geo.rotation_angle_deg(T[:3, :3] @ T_true[:3, :3].T)),
                "offset_mm": float(np.linalg.norm(geo.inv(T)[:3, 3] - geo.inv(T_true)[:3, 3]))}

    out = {"fiducials": {n: float(np.linalg.norm(p - true_fiducials_M[n])) for n, p in fiducials_M.items()},
           "head_frame": frame(T_frame_M)}
    fin = np.isfinite(electrodes_M).all(1) & np.isfinite(true_M).all(1)
    if head and fin.sum() >= 3:
        G = geo.rigid_fit(electrodes_M[fin], true_M[fin])  # the montage's place in M, taken out
        out["fiducials_to_electrodes"] = {n: float(np.linalg.norm(geo.transform_points(G, p) - true_fiducials_M[n]))
                                          for n, p in fiducials_M.items()}
        out["head_frame_to_electrodes"] = frame(T_frame_M @ geo.inv(G))
    return out


def triangulate(origins: np.ndarray, directions: np.ndarray, inlier_k: float, inlier_min_mm: float
                ) -> tuple[np.ndarray, int, int, float, float]:
    """The point nearest, in the least-squares sense, to the rays ``origins + t directions`` (V, 3; unit
    directions): a pixel seen in many registered frames, such as a 2D network's fiducial, which need not lie on
    the surface a frame shows. Rays farther from it than the robust cut (as :func:`fuse_views`) are dropped
    and it is solved again. Returns the point, the rays kept and rejected, their RMS distance from it, and
    the 95 % radius as :func:`fuse_views` gives it (NaN point: fewer than 2 rays, or all parallel)."""
    o, d = np.asarray(origins, dtype=float), np.asarray(directions, dtype=float)
    keep = np.isfinite(o).all(1) & np.isfinite(d).all(1)
    nan = (np.full(3, np.nan), 0, 0, float("nan"), float("nan"))

    def solve(k):
        P = np.eye(3)[None] - d[k, :, None] * d[k, None, :]  # projections onto each ray's normal plane
        A, b = P.sum(0), np.einsum("vij,vj->i", P, o[k])
        if np.linalg.cond(A) > 1e8:
            return None
        return np.linalg.solve(A, b)

    def dist(X):
        r = X - o
        return np.linalg.norm(r - np.sum(r * d, axis=1, keepdims=True) * d, axis=1)

    if keep.sum() < 2 or (X := solve(keep)) is None:
        return nan
    r = dist(X)
    cut = max(float(inlier_k) * 1.4826 * float(np.median(r[keep])), float(inlier_min_mm))
    inl = keep & (r <= cut)
    if inl.sum() >= 2 and (Y := solve(inl)) is not None:
        X = Y
    else:
        inl = keep
    r = dist(X)[inl]
    rms = float(np.sqrt(np.mean(r**2)))
    n = int(inl.sum())
    return X, n, int(keep.sum()) - n, rms, float(np.sqrt(CHI2_3_95) * rms / np.sqrt(3.0) / np.sqrt(n))
