"""The paper's label transfer (2.2): a reference annotation carried to every frame.

Eq. (1): ``T_EF_EL_i = inv(T_R_EF_ref) T_R_K T_K_EL_i``, the electrodes fixed in the flange
frame; eq. (2): ``T_K_EL_i^j = inv(T_R_K) T_R_EF^j T_EF_EL_i`` in every frame j. The position
is the 3D label (K, mm). The pixel label is the nearest point of frame j's point cloud to it,
projected into the (registered) image. Also here: the 3D point under a click (annotations)
and the surface normal there.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import pandas as pd
from tqdm import tqdm

from ..core import geometry as geo
from ..core.camera import PinholeCamera
from ..core.data import FIDUCIALS, SessionFrames
from ..core.errors import ArtifactError


def transfer_labels(T_R_EF_ref: np.ndarray, T_R_K: np.ndarray, electrodes_K_ref: np.ndarray,
                    T_R_EF: np.ndarray) -> np.ndarray:
    """Electrode positions in K for every frame (F, N, 3), mm, by the paper's eq. (1) and (2).

    ``T_R_EF_ref`` (4, 4): the flange pose of the annotated frame; ``T_R_K`` (4, 4): the
    calibration; ``electrodes_K_ref`` (N, 3): the annotated electrodes in K (identity
    orientation, so only positions matter); ``T_R_EF`` (F, 4, 4): the flange poses.
    """
    T_EF_EL = geo.inv(T_R_EF_ref) @ T_R_K  # eq. (1) without the per-electrode T_K_EL_i
    electrodes_EF = geo.transform_points(T_EF_EL, np.asarray(electrodes_K_ref, dtype=float))
    T_K_EF = geo.inv(T_R_K)[None] @ np.asarray(T_R_EF, dtype=float)  # eq. (2)
    return geo.transform_points(T_K_EF, np.broadcast_to(electrodes_EF, (len(T_K_EF),) + electrodes_EF.shape))


def _ray_angles(camera: PinholeCamera, p_dir: np.ndarray, us: np.ndarray, vs: np.ndarray) -> np.ndarray:
    rays = camera.pixel_rays[vs, us]
    rays = rays / np.linalg.norm(rays, axis=-1, keepdims=True)
    return np.arccos(np.clip(rays @ p_dir, -1.0, 1.0))


def nearest_points(depth_mm: np.ndarray, K_intrinsics: PinholeCamera, points_K: np.ndarray,
                   radius: int = 6) -> tuple[np.ndarray, np.ndarray]:
    """Nearest point of a depth frame's organized point cloud to each of ``points_K`` (N, 3), mm.

    Returns the cloud points (N, 3) and their pixels (N, 2) (integer u, v; NaN where the
    frame has no valid depth at all). Instead of a KD-tree per frame, each point is
    projected and a pixel window around it searched. The window is large enough to be
    exact once the best distance found, d, is at most ``|p| sin(theta)``, with theta the
    smallest angle between p's line of sight and the rays just outside the window: any
    cloud point outside lies on such a ray, at least that far from p. Otherwise the window
    doubles until the bound holds (or it covers the image).
    """
    cam = K_intrinsics
    depth = np.asarray(depth_mm)
    H, W = cam.shape
    pts = np.asarray(points_K, dtype=float).reshape(-1, 3)
    out_p = np.full(pts.shape, np.nan)
    out_uv = np.full((len(pts), 2), np.nan)
    uv0 = cam.project(pts)
    for k, p in enumerate(pts):
        norm_p = np.linalg.norm(p)
        if not np.isfinite(uv0[k]).all() or norm_p == 0:
            u0, v0, r = W // 2, H // 2, max(H, W)  # behind the camera: search everything
        else:
            u0 = int(np.clip(np.rint(uv0[k, 0]), 0, W - 1))
            v0 = int(np.clip(np.rint(uv0[k, 1]), 0, H - 1))
            r = radius
        p_dir = p / norm_p if norm_p > 0 else np.array([0.0, 0.0, 1.0])
        while True:
            v_lo, v_hi, u_lo, u_hi = max(v0 - r, 0), min(v0 + r + 1, H), max(u0 - r, 0), min(u0 + r + 1, W)
            z = depth[v_lo:v_hi, u_lo:u_hi].astype(float)
            cloud = cam.pixel_rays[v_lo:v_hi, u_lo:u_hi] * z[..., None]
            d2 = np.sum((cloud - p) ** 2, axis=-1)
            d2[z <= 0] = np.inf
            i = int(np.argmin(d2))
            best = d2.flat[i]
            covers = v_lo == 0 and u_lo == 0 and v_hi == H and u_hi == W
            if covers:
                break
            if np.isfinite(best):
                # the ring of pixels just outside the window (those inside the image)
                ring_u, ring_v = [], []
                for vv in (v0 - r - 1, v0 + r + 1):
                    if 0 <= vv < H:
                        us = np.arange(max(u0 - r - 1, 0), min(u0 + r + 2, W))
                        ring_u.append(us)
                        ring_v.append(np.full(len(us), vv))
                for uu in (u0 - r - 1, u0 + r + 1):
                    if 0 <= uu < W:
                        vs = np.arange(max(v0 - r, 0), min(v0 + r + 1, H))
                        ring_u.append(np.full(len(vs), uu))
                        ring_v.append(vs)
                if not ring_u:
                    break
                theta = _ray_angles(cam, p_dir, np.concatenate(ring_u), np.concatenate(ring_v)).min()
                if theta < np.pi / 2 and np.sqrt(best) <= norm_p * np.sin(theta):
                    break
            r *= 2
        if np.isfinite(best):
            vi, ui = np.unravel_index(i, d2.shape)
            out_p[k] = cloud[vi, ui]
            out_uv[k] = (u_lo + ui, v_lo + vi)
    return out_p, out_uv


def depth_at_click(depth_mm: np.ndarray, camera: PinholeCamera, uv: np.ndarray, search_px: int) -> tuple[np.ndarray, float]:
    """3D point (K, mm) under a click (u, v) in the registered image, and the pixel distance
    of the depth used. A click on a hole takes the median depth of the valid pixels nearest
    to it within ``search_px``; raises ValueError when there are none."""
    H, W = camera.shape
    u, v = float(uv[0]), float(uv[1])
    ui, vi = int(np.rint(u)), int(np.rint(v))
    if not (0 <= ui < W and 0 <= vi < H):
        raise ValueError(f"click ({u:.1f}, {v:.1f}) is outside the {W}x{H} image")
    d = int(depth_mm[vi, ui])
    if d > 0:
        return camera.backproject_pixels(np.array([u, v]), d), 0.0
    for r in range(1, search_px + 1):
        win = depth_mm[max(vi - r, 0) : vi + r + 1, max(ui - r, 0) : ui + r + 1]
        valid = win[win > 0]
        if valid.size:
            return camera.backproject_pixels(np.array([u, v]), float(np.median(valid))), float(r)
    raise ValueError(f"no depth within {search_px} px of the click ({u:.1f}, {v:.1f})")


def surface_normal(depth_mm: np.ndarray, camera: PinholeCamera, uv: np.ndarray, radius: int = 3) -> np.ndarray:
    """Unit surface normal (K) at a pixel from a plane fit to the nearby cloud, facing the camera."""
    H, W = camera.shape
    ui, vi = int(np.rint(uv[0])), int(np.rint(uv[1]))
    sl = (slice(max(vi - radius, 0), vi + radius + 1), slice(max(ui - radius, 0), ui + radius + 1))
    z = depth_mm[sl].astype(float)
    pts = (camera.pixel_rays[sl] * z[..., None])[z > 0]
    if len(pts) < 3:
        return np.full(3, np.nan)
    c = pts.mean(0)
    n = np.linalg.svd(pts - c)[2][2]
    return -n if n @ c > 0 else n



def points_at_pixels(depth_mm: np.ndarray, camera: PinholeCamera, uv: np.ndarray, search_px: int) -> np.ndarray:
    """3D points (N, 3) (K, mm) under pixels (N, 2) by :func:`depth_at_click`; NaN where there is no depth."""
    out = np.full((len(uv), 3), np.nan)
    for k, q in enumerate(np.asarray(uv, dtype=float)):
        try:
            out[k] = depth_at_click(depth_mm, camera, q, search_px)[0]
        except ValueError:
            pass  # no depth near the pixel: a pixel label without a 3D one
    return out


WORKSPACE_RANGE_MM = (200.0, 5000.0)  # an RGB-D camera's range; a unit mix-up in T_R_K lands far outside


def check_camera_sees_workspace(T_R_K: np.ndarray, workspace_center_R, where: str) -> None:
    """The calibrated camera must look at the robot's workspace: its centre in front of K, within
    :data:`WORKSPACE_RANGE_MM` (a calibration in the wrong unit or of another rig is not)."""
    p = geo.transform_points(geo.inv(T_R_K), np.asarray(workspace_center_R, dtype=float))
    d = float(np.linalg.norm(p))
    lo, hi = WORKSPACE_RANGE_MM
    if p[2] <= 0 or not lo <= d <= hi:
        raise ArtifactError(f"{where}: T_R_K puts the workspace centre {d:.0f} mm from the camera "
                            f"({'in front' if p[2] > 0 else 'behind it'}); it must lie {lo:g}-{hi:g} mm in front "
                            "(a calibration in another unit, or of another rig?)")


def carry_to_reference_frame(T_R_K: np.ndarray, T_R_EF_ref: np.ndarray, T_R_EF_marked: np.ndarray,
                             points_K: np.ndarray, normals_K: np.ndarray | None = None):
    """Electrodes marked each in a frame of its own as the reference frame would see them:
    eq. (1) with the pose of the frame each was marked in (``T_R_EF_marked`` (N, 4, 4)), then eq. (2)
    with the reference frame's. Eq. (1) with the reference frame's pose then puts every electrode
    exactly where eq. (1) with its own frame's pose does, so every consumer of a one-frame reference
    (labels, phantom, label quality, export) takes a reference that spans frames unchanged.
    Returns points (N, 3) and, with ``normals_K``, normals (N, 3), in K of the reference frame."""
    T = geo.inv(T_R_K)[None] @ T_R_EF_ref[None] @ geo.inv(np.asarray(T_R_EF_marked, dtype=float)) @ T_R_K[None]
    points = np.einsum("nij,nj->ni", T[:, :3, :3], points_K) + T[:, :3, 3]
    if normals_K is None:
        return points
    return points, np.einsum("nij,nj->ni", T[:, :3, :3], normals_K)


def carry_marked(T_R_K: np.ndarray, session: SessionFrames, reference_frame: int, marked, names: list[str],
                 points_K: np.ndarray, where: str, normals_K: np.ndarray | None = None):
    """:func:`carry_to_reference_frame` for points ``names`` marked in the frames ``marked`` of a session:
    their flange poses looked up (a missing frame names the point and ``where``)."""
    T_marked = np.stack([session.pose_of(int(f), f"{where}: {n}") for n, f in zip(names, marked)])
    return carry_to_reference_frame(T_R_K, session.pose_of(int(reference_frame), where), T_marked, points_K,
                                    normals_K)


@dataclass(frozen=True)
class Reference:
    """The reference annotation as eq. (1) takes it, in the cap's order: each electrode's position and
    normal (N, 3) in K of the reference frame ``frame``. A reference that spans frames (``frames`` (N,),
    the frame each electrode was marked in) is carried there (:func:`carry_marked`); ``marked_K`` and
    ``marked_normals_K`` keep the electrodes as marked, in K of their own frames (None: all in ``frame``)."""

    names: list[str]
    frame: int
    frames: np.ndarray
    points_K: np.ndarray
    normals_K: np.ndarray
    marked_K: np.ndarray | None = None
    marked_normals_K: np.ndarray | None = None


def prepare_reference(T_R_K: np.ndarray, annotation: dict, session: SessionFrames, where: str,
                      workspace_center_R, handeye: str) -> tuple[Reference, np.ndarray]:
    """What eq. (1) and (2) start from, checked: the reference annotation (``annotation``: the mapping the
    artifact reader gives, with names, frame, frames, points_K, normals_K) as a :class:`Reference` carried
    to its reference frame, and that frame's flange pose ``T_R_EF_ref``. ``T_R_K`` (the calibration in
    ``handeye``) must see the workspace."""
    check_camera_sees_workspace(T_R_K, workspace_center_R, handeye)
    frame, frames = int(annotation["frame"]), np.asarray(annotation["frames"], dtype=int)
    T_R_EF_ref = session.pose_of(frame, where)
    ref = Reference(list(annotation["names"]), frame, frames, annotation["points_K"], annotation["normals_K"])
    if np.any(frames != frame):
        points, normals = carry_marked(T_R_K, session, frame, frames, ref.names, ref.points_K, where, ref.normals_K)
        ref = dataclasses.replace(ref, points_K=points, normals_K=normals, marked_K=ref.points_K,
                                  marked_normals_K=ref.normals_K)
    return ref, T_R_EF_ref


def with_fiducials(ref: Reference, annotation: dict, T_R_K: np.ndarray, session: SessionFrames, where: str) -> Reference:
    """``ref`` with the annotation's NAS, LPA, RPA after its electrodes, as targets like them (no normal: they
    need not face the camera to be labelled); those marked in frames of their own carried to the reference
    frame as the electrodes are. ``annotation``: the reference file's mapping (its ``fiducials`` list)."""
    fids = {f["name"]: f for f in annotation.get("fiducials", [])}
    missing = [n for n in FIDUCIALS if n not in fids]
    if missing:
        raise ArtifactError(f"{where}: no fiducial(s) {missing}; mark them with the annotation tool (eegexp annotate-ui, "
                            "reference mode), or set labels.fiducials=false to learn the electrodes alone")
    raw = np.array([[fids[n]["x"], fids[n]["y"], fids[n]["z"]] for n in FIDUCIALS], dtype=float)
    marked = np.array([int(fids[n].get("frame", ref.frame)) for n in FIDUCIALS])
    pts = raw if np.all(marked == ref.frame) else carry_marked(T_R_K, session, ref.frame, marked, list(FIDUCIALS), raw,
                                                               where)
    nan = np.full((len(FIDUCIALS), 3), np.nan)
    return dataclasses.replace(
        ref, names=[*ref.names, *FIDUCIALS], frames=np.concatenate([ref.frames, marked]),
        points_K=np.vstack([ref.points_K, pts]), normals_K=np.vstack([ref.normals_K, nan]),
        marked_K=None if ref.marked_K is None else np.vstack([ref.marked_K, raw]),
        marked_normals_K=None if ref.marked_normals_K is None else np.vstack([ref.marked_normals_K, nan]))


# --- annotations: clicks to 3D ------------------------------------------------------------

def clicks_to_reference(session: SessionFrames, frame: int, names: list[str], clicks: np.ndarray, search_px: int,
                        annotator: str, frames: list[int] | None = None) -> dict:
    """The reference annotation from clicks: 3D (K, mm) via the frame's depth, normals, provenance.
    ``frames``: the frame each electrode was clicked in (a reference that spans frames; ``frame`` is
    then the reference frame, where the fiducials are); None: all in ``frame``."""
    camera = session.camera.depth
    depths: dict[int, np.ndarray] = {}
    electrodes = []
    for i, (name, uv) in enumerate(zip(names, clicks)):
        fr = int(frame if frames is None else frames[i])
        if fr not in depths:
            depths[fr] = session.load_depth(fr)
        depth = depths[fr]
        try:
            p, searched = depth_at_click(depth, camera, uv, search_px)
        except ValueError as e:
            raise ArtifactError(f"{session.describe(fr)}: electrode {name}: {e}") from None
        n = surface_normal(depth, camera, uv)
        electrodes.append({
            "name": name, "u": float(uv[0]), "v": float(uv[1]),
            "x": float(p[0]), "y": float(p[1]), "z": float(p[2]),
            "normal": [float(x) for x in n], "depth_search_px": searched,
            **({} if frames is None or fr == int(frame) else {"frame": fr}),
        })
    return {
        "session": session.name, "frame": int(frame), "annotator": annotator,
        "units": "px (u, v in the registered image); mm (x, y, z in K)", "orientation": "identity",
        "electrodes": electrodes,
    }


def clicks_to_3d(session: SessionFrames, clicks: pd.DataFrame, search_px: int) -> pd.DataFrame:
    """Manual clicks (frame, electrode, u, v) with x, y, z (K, mm) added through each frame's depth."""
    camera = session.camera.depth
    xyz = np.full((len(clicks), 3), np.nan)
    for fr, idx in clicks.groupby("frame").groups.items():
        rows = [clicks.index.get_loc(k) for k in idx]
        xyz[rows] = points_at_pixels(session.load_depth(int(fr)), camera, clicks.loc[idx, ["u", "v"]].to_numpy(float),
                                     search_px)
    out = clicks.copy()
    out[["x", "y", "z"]] = xyz
    return out


# --- a session's labels ------------------------------------------------------------------

def generate_labels(session: SessionFrames, T_R_K: np.ndarray, reference: Reference, T_R_EF_ref: np.ndarray,
                    visible_max_distance_mm: float, radius: int, progress: bool = True,
                    refined: dict | None = None, pixel: str = "nearest") -> pd.DataFrame:
    """Labels of every frame of a capture session: a row per frame and electrode with its 3D label
    (x, y, z; K, mm), its pixel label (u, v), whether it is visible and its distance to the nearest
    cloud point (``distance_mm``).

    The paper's: eq. (1) and (2), and the nearest cloud point's pixel. ``refined``: the
    electrodes ``points_M``/``normals_M`` (N, 3) in the phantom's model frame and each frame's pose
    ``T_M_K`` (F, 4, 4), in the frames' order; the labels are then ``inv(T_M_K) p_M``. ``pixel``:
    ``nearest`` (the paper) or ``project``, the 3D label projected into the image (sub-pixel); the
    fiducials' pixels are always projected (a landmark off the surface seen, or hidden: its projection is
    where it is, the nearest cloud point would be a point of the silhouette)."""
    camera = session.camera.depth
    T_R_EF = session.T_R_EF
    if refined is None:
        labels_K = transfer_labels(T_R_EF_ref, T_R_K, reference.points_K, T_R_EF)
        # the electrodes' normals ride along: rotation of eq. (2) times eq. (1)
        R = (geo.inv(T_R_K)[None] @ T_R_EF @ (geo.inv(T_R_EF_ref) @ T_R_K)[None])[:, :3, :3]
        normals = np.einsum("fij,nj->fni", R, reference.normals_K)
    else:
        T_K_M = geo.inv(np.asarray(refined["T_M_K"], dtype=float))
        labels_K = np.einsum("fij,nj->fni", T_K_M[:, :3, :3], refined["points_M"]) + T_K_M[:, None, :3, 3]
        normals = np.einsum("fij,nj->fni", T_K_M[:, :3, :3], refined["normals_M"])
    names = reference.names
    fid = np.isin(names, FIDUCIALS)
    recs = []
    for j, fr in enumerate(tqdm(session.frames, desc=f"labels {session.name}", unit="frame",
                                disable=not progress, mininterval=1.0)):
        depth = session.load_depth(int(fr))
        near, uv = nearest_points(depth, camera, labels_K[j], radius)
        if pixel == "project":
            uv = camera.project(labels_K[j])
        elif fid.any():
            uv[fid] = camera.project(labels_K[j][fid])
        dist = np.linalg.norm(near - labels_K[j], axis=1)
        facing = np.sum(normals[j] * -labels_K[j], axis=1) > 0
        visible = (dist <= visible_max_distance_mm) & (facing | ~np.isfinite(normals[j]).all(1))
        for i, name in enumerate(names):
            recs.append((int(fr), name, *labels_K[j, i], *uv[i], bool(visible[i]), float(dist[i])))
    return pd.DataFrame.from_records(recs, columns=["frame", "electrode", "x", "y", "z", "u", "v", "visible",
                                                    "distance_mm"])
