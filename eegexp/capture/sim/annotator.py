"""Simulated annotators: a person's clicks, made from the simulator's truth with pixel noise.

They are the only code, besides tests, that reads ``capture/*/truth/``. What they write is
exactly what a person's annotation (the annotation tool) writes.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ...artifacts import capture as cap
from ...core import geometry as geo
from ...core.camera import PinholeCamera
from ...core.errors import ConfigError


def read_truth(capture_dir: Path) -> pd.DataFrame:
    return cap.read_truth_electrodes(capture_dir, ["frame", "electrode", "z", "u", "v", "visible", "cos_view"])


def clearly_visible(truth: pd.DataFrame, min_cos: float) -> pd.Series:
    """Electrodes a person can mark: unoccluded and seen face-on enough (``cos_view >= min_cos``;
    the centre of an electrode seen edge-on cannot be found)."""
    return truth["visible"].astype(bool) & (truth["cos_view"] >= min_cos)


# how often the simulated annotator clicks an electrode again whose click slipped off it
RECLICKS = 20
# a click whose depth is this close to its electrode's true depth (mm) is on it; farther, it is on the wall
ON_ELECTRODE_MM = 10.0


def reference_clicks(capture_dir: Path, names: list[str], frame: int | None, noise_px: float,
                     seed: int, search_px: int = 5) -> tuple[int, np.ndarray]:
    """The reference frame and one click (u, v) per electrode, in ``names``' order.

    With ``frame`` None the annotator picks the frame a careful person would: every
    electrode visible with the depth under it agreeing with its true depth (no silhouette
    edge, no hole), and among those the one whose most oblique electrode is seen the most
    face-on. A click whose noise moves it off the electrode (the depth it gets, a hole's
    searched within ``search_px`` as the annotation does, more than 10 mm from the
    electrode's: the wall behind a grazing view; no depth at all is left to the annotation,
    which names it) is one a person sees and makes again, up to
    RECLICKS times; the first clicks are the same draws as ever, so a reference whose clicks
    all landed is unchanged.
    """
    truth = read_truth(capture_dir)
    truth = truth[truth["electrode"].isin(names)]
    if frame is None:
        best, best_cos = None, -np.inf
        for f, rows in truth.groupby("frame"):
            if len(rows) < len(names) or not rows["visible"].astype(bool).all():
                continue
            worst = rows["cos_view"].min()
            if worst <= best_cos:
                continue
            depth = cap.read_depth(capture_dir, int(f))
            u = np.rint(rows["u"].to_numpy()).astype(int)
            v = np.rint(rows["v"].to_numpy()).astype(int)
            inside = (u >= 0) & (u < depth.shape[1]) & (v >= 0) & (v < depth.shape[0])
            if inside.all() and np.all(np.abs(depth[v, u] - rows["z"].to_numpy()) < ON_ELECTRODE_MM):
                best, best_cos = int(f), worst
        if best is None:
            raise ConfigError(
                f"labels.reference_frame: no frame of {capture_dir} gives a clear view of all of {names}; "
                "pick one by hand"
            )
        frame = best
    rows = truth[truth["frame"] == frame].set_index("electrode")
    if rows.empty:
        raise ConfigError(f"labels.reference_frame: frame {frame} is not in {capture_dir}")
    hidden = [n for n in names if n not in rows.index or not bool(rows.loc[n, "visible"])]
    if hidden:
        raise ConfigError(f"labels.reference_frame: electrode(s) {hidden} are not visible in frame {frame}")
    rng = np.random.default_rng([seed, 41, frame])
    uv = rows.loc[names, ["u", "v"]].to_numpy(dtype=float)
    clicks = uv + noise_px * rng.standard_normal(uv.shape)
    depth = cap.read_depth(capture_dir, int(frame))
    z = rows.loc[names, "z"].to_numpy(dtype=float)
    for i, name in enumerate(names):
        for again in range(RECLICKS + 1):
            got = _click_depth(depth, clicks[i, 0], clicks[i, 1], search_px)
            if got == 0.0 or abs(got - z[i]) < ON_ELECTRODE_MM:  # no depth at all: the annotation's own error names it
                break
            if again == RECLICKS:
                raise ConfigError(f"labels.reference_frame: in frame {frame} of {capture_dir}, no click on electrode "
                                  f"{name} gets its depth ({RECLICKS} tries, {noise_px} px noise); pick another frame")
            clicks[i] = uv[i] + noise_px * np.random.default_rng([seed, 41, frame, i, again]).standard_normal(2)
    return frame, clicks


def _click_depth(depth: np.ndarray, u: float, v: float, search_px: int) -> float:
    """The depth (mm) a click at (u, v) gets, by the annotation's rule (transfer.depth_at_click): its pixel's,
    else the median of the valid pixels nearest to it within ``search_px``; 0 where there are none."""
    ui, vi = int(np.rint(u)), int(np.rint(v))
    H, W = depth.shape
    if not (0 <= ui < W and 0 <= vi < H):
        return 0.0
    if depth[vi, ui] > 0:
        return float(depth[vi, ui])
    for r in range(1, search_px + 1):
        win = depth[max(vi - r, 0) : vi + r + 1, max(ui - r, 0) : ui + r + 1]
        if (win > 0).any():
            return float(np.median(win[win > 0]))
    return 0.0


def reference_clicks_per_electrode(capture_dir: Path, names: list[str], noise_px: float, seed: int,
                                   search_px: int = 5) -> tuple[int, list[int], np.ndarray]:
    """A reference that spans frames: each electrode clicked in the frame that shows it most
    face-on, among those where it is visible and the depth its click gets (the click with its noise, a
    hole's depth searched within ``search_px`` as the annotation does) agrees with its true depth: a
    click that slips off the scalp onto the wall behind is one a person sees and makes again. Returns
    the reference frame (the one most electrodes were clicked in; the fiducials are digitized there),
    each electrode's frame, and the clicks (u, v) in ``names``' order."""
    truth = read_truth(capture_dir)
    truth = truth[truth["electrode"].isin(names) & truth["visible"].astype(bool)]
    depths: dict[int, np.ndarray] = {}
    frames, uv = [], []
    for i, name in enumerate(names):
        rows = truth[truth["electrode"] == name].sort_values(["cos_view", "frame"], ascending=[False, True])
        pick = None
        for r in rows.itertuples():
            f = int(r.frame)
            if f not in depths:
                depths[f] = cap.read_depth(capture_dir, f)
            click = np.array([r.u, r.v]) + noise_px * np.random.default_rng([seed, 41, f, i]).standard_normal(2)
            if abs(_click_depth(depths[f], click[0], click[1], search_px) - r.z) < ON_ELECTRODE_MM:
                pick = (f, click)
                break
        if pick is None:
            raise ConfigError(f"labels.reference_mode: no frame of {capture_dir} gives a clear view of electrode "
                              f"{name}; capture more frames or mark it by hand")
        frames.append(pick[0])
        uv.append(pick[1])
    counts = pd.Series(frames).value_counts()
    reference = int(min(counts.index[counts == counts.max()]))
    return reference, frames, np.asarray(uv, dtype=float)


def manual_clicks(capture_dir: Path, names: list[str], noise_px: float, seed: int, min_cos: float) -> pd.DataFrame:
    """One click per clearly visible electrode in every frame of a session: frame, electrode, u, v."""
    truth = read_truth(capture_dir)
    vis = truth[clearly_visible(truth, min_cos) & truth["electrode"].isin(names)].copy()
    rng = np.random.default_rng([seed, 43])
    vis[["u", "v"]] = vis[["u", "v"]].to_numpy(dtype=float) + noise_px * rng.standard_normal((len(vis), 2))
    return vis[["frame", "electrode", "u", "v"]].reset_index(drop=True)


def reference_fiducials(capture_dir: Path, frame: int, noise_mm: float | None = None, seed: int = 0) -> list[dict]:
    """The nasion and preauricular points of the phantom in K at ``frame``, as a person would
    digitize them (a stylus on the phantom, in 3D; they need not be in view), with their pixel;
    ``noise_mm``: the digitizer's error, isotropic Gaussian per axis (None: none). Empty where the
    truth has none.

    The point is given as the camera's model puts it, as a click at its true pixel would be: the pixel
    the true camera sees it at, back through the session's camera.json at its true depth. A digitizer
    brought into K through what the camera sees shares the camera's intrinsics' error (its principal
    point, 1 px at most here: up to 3 mm at 1 m), as every point from the depth images does; in the true
    K it would stand that far from all of them. A point outside the image keeps its true place."""
    static = cap.read_truth_static(capture_dir) or {}
    if "fiducials_H" not in static:
        return []
    poses = cap.read_truth_poses(capture_dir).set_index("frame")
    T_K_H = geo.pose_to_T(poses.loc[frame, ["K_x", "K_y", "K_z", "K_rx", "K_ry", "K_rz"]].to_numpy(float))
    pts = geo.transform_points(T_K_H, np.asarray(static["fiducials_H"], dtype=float))
    source = "simulated digitizer (truth)"
    if noise_mm:
        pts = pts + noise_mm * np.random.default_rng([seed, 53, int(frame)]).standard_normal(pts.shape)
        source = f"simulated digitizer (truth + {noise_mm} mm noise)"
    true_camera = PinholeCamera.from_dict(static["depth_camera"], str(cap.session(capture_dir).truth_static))
    uv = true_camera.project(pts)
    H, W = true_camera.shape
    seen = (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)  # outside: the model holds no more
    pts[seen] = cap.read_camera(capture_dir).depth.backproject_pixels(uv[seen], pts[seen, 2])
    return [{"name": n, "x": float(p[0]), "y": float(p[1]), "z": float(p[2]), "u": float(q[0]), "v": float(q[1]),
             "source": source} for n, p, q in zip(static["fiducial_names"], pts, uv)]


def fiducial_view_marks(capture_dir: Path, ref_frame: int, n_views: int, noise_mm: float | None,
                        seed: int) -> list[dict]:
    """The fiducials digitized again in ``n_views - 1`` frames besides ``ref_frame``, spread evenly over
    the session (as :func:`reference_fiducials`: a stylus on the phantom at those robot poses, in K; they
    need not be in view, and on this rig the camera, looking down on the cap, sees the nasion and the ears
    at grazing angles if at all), each with its ``frame``. Empty where the truth has no fiducials."""
    frames = [int(f) for f in cap.read_truth_poses(capture_dir)["frame"] if int(f) != int(ref_frame)]
    if n_views <= 1 or not frames:
        return []
    pick = np.unique(np.linspace(0, len(frames) - 1, min(n_views - 1, len(frames))).round().astype(int))
    return [{**f, "frame": frames[j]} for j in pick
            for f in reference_fiducials(capture_dir, frames[j], noise_mm, seed)]
