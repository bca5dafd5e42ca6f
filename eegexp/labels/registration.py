"""Labels better than the calibration allows: each frame's own point cloud says where
the phantom is.

The phantom is rigid and fixed to the flange, so eq. (2)'s pose of it in frame j,
``T_EF_K^j = inv(T_R_EF^j) T_R_K``, is only as good as the calibration and the robot. Here a
model of the phantom (the reference frame's cloud, or a TSDF fusion of many training frames, in
the flange frame EF as the calibration sees it) is registered rigidly to each frame's cloud,
cropped around the transferred labels, starting from eq. (2): Open3D's point-to-plane ICP with a
robust (Tukey) kernel, then optionally its colored ICP, which the cap's texture and the electrodes
pin where a near-spherical head lets plain ICP slide. A fit is accepted only within limits on
fitness, inlier RMSE and the size of the correction; otherwise the frame keeps eq. (2) and says why.

The model is the frame in which everything lives: the electrodes (from the click, or estimated
from many views: :mod:`eegexp.labels.views`), the fiducials, and each frame's refined pose. Open3D is
imported where it is used, so worker processes set their thread count first.
"""

from __future__ import annotations

import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from multiprocessing import get_context

import numpy as np
from tqdm import tqdm

from ..core import geometry as geo
from ..core.camera import PinholeCamera, RGBDCamera, register_color_to_depth
from ..core.data import PhantomModel, SessionFrames
from .settings import FuseSettings, RefineSettings

# why a frame kept its eq. (2) pose (the registration table's `reason`; "" = refined)
REASONS = ("no_depth", "fitness", "coverage", "rmse", "correction")


@dataclass(frozen=True)
class Registration:
    """One frame's registration: the pose used for its labels and how it was found."""

    frame: int
    T_EF_K: np.ndarray  # the pose its labels use: refined, or eq. (2)'s where not accepted
    T_EF_K_init: np.ndarray  # eq. (2)'s
    fitness: float
    coverage: float
    rmse_mm: float
    n_points: int
    correction_mm: float  # the largest displacement of an electrode by the correction
    correction_deg: float
    reason: str  # "" (refined) or one of REASONS

    @property
    def accepted(self) -> bool:
        return self.reason == ""


# --- clouds ---------------------------------------------------------------------------------

def crop_window(camera: PinholeCamera, center_K: np.ndarray, radius_mm: float) -> tuple[slice, slice] | None:
    """The depth image's window that holds a sphere (K, mm): its projected bounding box (None: out of view)."""
    c = np.asarray(center_K, dtype=float)
    if c[2] <= radius_mm:
        return None
    # the box of the sphere's 8 extreme points, projected (distortion included), with a margin
    corners = c + radius_mm * np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 0)])
    uv = camera.project(corners)
    if not np.isfinite(uv).all():
        return None
    u0, v0 = np.floor(uv.min(0)).astype(int) - 2
    u1, v1 = np.ceil(uv.max(0)).astype(int) + 3
    u0, v0, u1, v1 = max(u0, 0), max(v0, 0), min(u1, camera.width), min(v1, camera.height)
    if u1 <= u0 or v1 <= v0:
        return None
    return slice(v0, v1), slice(u0, u1)


def crop_cloud(depth_mm: np.ndarray, camera: RGBDCamera, center_K: np.ndarray, radius_mm: float,
               color: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None]:
    """The frame's points (M, 3) (K, mm) within ``radius_mm`` of ``center_K``, and their registered
    colors (M, 3) RGB in [0, 1] when the color image is given (None otherwise)."""
    win = crop_window(camera.depth, center_K, radius_mm)
    if win is None:
        return np.zeros((0, 3)), (np.zeros((0, 3)) if color is not None else None)
    z = np.asarray(depth_mm, dtype=float)[win]
    pts = camera.depth.pixel_rays[win] * z[..., None]
    keep = (z > 0) & (np.sum((pts - center_K) ** 2, axis=-1) < radius_mm**2)
    rgb = None
    if color is not None:
        reg = register_color_to_depth(color, depth_mm, camera, window=win)
        keep &= reg.reshape(-1, reg.shape[-1]).any(-1).reshape(keep.shape)  # black: the color camera saw nothing
        rgb = reg[keep][:, ::-1].astype(float) / 255.0  # the capture's images are BGR
    return pts[keep], rgb


def bounding_sphere(points: np.ndarray, margin_mm: float) -> tuple[np.ndarray, float]:
    """Centre and radius of a sphere around ``points`` (N, 3): their mean, the farthest one plus a margin."""
    c = np.asarray(points, dtype=float).mean(0)
    return c, float(np.linalg.norm(points - c, axis=1).max()) + float(margin_mm)


# --- the model ------------------------------------------------------------------------------

def _orient_normals_to(pc, viewpoint: np.ndarray) -> None:
    """Normals point to ``viewpoint``'s side (the camera that saw them)."""
    import open3d as o3d

    n = np.asarray(pc.normals)
    p = np.asarray(pc.points)
    flip = np.sum(n * (viewpoint - p), axis=1) < 0
    n[flip] *= -1
    pc.normals = o3d.utility.Vector3dVector(n)


def model_from_frame(depth_mm: np.ndarray, color: np.ndarray, camera: RGBDCamera, T_EF_K: np.ndarray,
                     center_K: np.ndarray, radius_mm: float, voxel_mm: float) -> PhantomModel:
    """The model from one frame's cropped cloud (the reference frame's): voxel-averaged, normals
    from the neighbourhood, facing the camera; in EF through ``T_EF_K``."""
    import open3d as o3d

    pts, rgb = crop_cloud(depth_mm, camera, center_K, radius_mm, color)
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    pc.colors = o3d.utility.Vector3dVector(rgb)
    pc = pc.voxel_down_sample(voxel_mm)
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=3.0 * voxel_mm, max_nn=30))
    _orient_normals_to(pc, np.zeros(3))
    pc.transform(T_EF_K)
    return PhantomModel.from_o3d(pc, "reference")


# --- one frame ------------------------------------------------------------------------------

def correction_size(T_init: np.ndarray, T: np.ndarray, electrodes_EF: np.ndarray) -> tuple[float, float]:
    """How far a correction moves the labels: the largest electrode displacement (mm) and its angle (deg)."""
    a = geo.transform_points(geo.inv(T_init), electrodes_EF)
    b = geo.transform_points(geo.inv(T), electrodes_EF)
    dR = T[:3, :3] @ T_init[:3, :3].T
    return float(np.linalg.norm(a - b, axis=1).max()), float(geo.rotation_angle_deg(dR))


def register_cloud(model_pc, points: np.ndarray, colors: np.ndarray | None, T_EF_K_init: np.ndarray,
                   electrodes_EF: np.ndarray, s: RefineSettings, frame: int = -1) -> Registration:
    """Register one frame's cropped cloud (K) to the model (EF), from eq. (2)'s ``T_EF_K_init``."""
    import open3d as o3d

    reg = o3d.pipelines.registration

    def kept(reason: str, fitness=float("nan"), coverage=float("nan"), rmse=float("nan"), n=0, c=(0.0, 0.0)):
        return Registration(frame, T_EF_K_init, T_EF_K_init, fitness, coverage, rmse, n, c[0], c[1], reason)

    src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=float)))
    if colors is not None:
        src.colors = o3d.utility.Vector3dVector(colors)
    src = src.voxel_down_sample(s.voxel_mm)
    n = len(src.points)
    if n < s.min_points:
        return kept("no_depth", n=n)
    crit = reg.ICPConvergenceCriteria(relative_fitness=1e-7, relative_rmse=1e-7, max_iteration=int(s.max_iterations))
    res = reg.registration_icp(src, model_pc, s.max_correspondence_mm, T_EF_K_init,
                               reg.TransformationEstimationPointToPlane(reg.TukeyLoss(k=s.robust_k_mm)), crit)
    T = res.transformation
    if s.method == "colored" and colors is not None and res.fitness > 0:
        src.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=3.0 * s.voxel_mm, max_nn=30))
        res = reg.registration_colored_icp(src, model_pc, s.colored_max_correspondence_mm, T,
                                           reg.TransformationEstimationForColoredICP(lambda_geometric=s.lambda_geometric),
                                           crit)
        T = res.transformation
    # fitness and RMSE of the final pose, judged at the geometric correspondence distance; coverage:
    # the share of the model's camera-facing points that found the frame's (half out of view: ~0.5)
    ev = reg.evaluate_registration(src, model_pc, s.max_correspondence_mm, T)
    cov = coverage(model_pc, src, T, s.max_correspondence_mm)
    corr = correction_size(T_EF_K_init, T, electrodes_EF)
    why = ("fitness" if ev.fitness < s.min_fitness else "coverage" if cov < s.min_coverage
           else "rmse" if ev.inlier_rmse > s.max_rmse_mm
           else "correction" if corr[0] > s.max_correction_mm or corr[1] > s.max_correction_deg else "")
    if why:
        return kept(why, ev.fitness, cov, ev.inlier_rmse, n, corr)
    return Registration(frame, np.asarray(T).copy(), T_EF_K_init, ev.fitness, cov, ev.inlier_rmse, n, corr[0], corr[1],
                        "")


def coverage(model_pc, src_K, T_EF_K: np.ndarray, max_distance_mm: float) -> float:
    """Share of the model's points facing the camera (at pose ``T_EF_K``) with a frame point within
    ``max_distance_mm``: low where part of the phantom is out of view or has no depth."""
    import open3d as o3d

    T_K_EF = geo.inv(T_EF_K)
    p = geo.transform_points(T_K_EF, np.asarray(model_pc.points))
    n = np.asarray(model_pc.normals) @ T_K_EF[:3, :3].T
    facing = np.sum(n * -p, axis=1) > 0.2 * np.linalg.norm(p, axis=1)
    if not facing.any():
        return 0.0
    tgt = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p[facing]))
    ev = o3d.pipelines.registration.evaluate_registration(tgt, src_K, max_distance_mm, np.eye(4))
    return float(ev.fitness)


# --- a session, in parallel -----------------------------------------------------------------

_WORKER: dict = {}


def _init_worker(model: PhantomModel, camera: RGBDCamera, threads: int | None = None) -> None:
    if threads is not None:  # a worker process: before Open3D's first import in it
        os.environ["OMP_NUM_THREADS"] = str(threads)
    _WORKER["model"] = model.o3d()
    _WORKER["camera"] = camera


def _register_frames(session: SessionFrames, jobs: list[tuple], electrodes_EF: np.ndarray, s: RefineSettings,
                     radius_mm: float) -> list[Registration]:
    model_pc, camera = _WORKER["model"], _WORKER["camera"]
    out = []
    for frame, T_init, center in jobs:
        depth = session.load_depth(frame)
        color = session.load_color(frame) if s.method == "colored" else None
        pts, rgb = crop_cloud(depth, camera, center, radius_mm, color)
        out.append(register_cloud(model_pc, pts, rgb, T_init, electrodes_EF, s, frame))
    return out


def register_session(session: SessionFrames, frames: np.ndarray, T_EF_K_init: np.ndarray, electrodes_EF: np.ndarray,
                     model: PhantomModel, s: RefineSettings, workers: int = 1,
                     progress: bool = True, desc: str = "refine") -> list[Registration]:
    """Register frames of a session to the model, ``workers`` processes side by side (1: here).

    ``frames`` (F,) of the session, ``T_EF_K_init`` (F, 4, 4) eq. (2)'s poses; the crop of frame j is a sphere
    around its transferred electrodes (``labels.refine.crop_margin_mm`` beyond the farthest)."""
    el_K = geo.transform_points(geo.inv(np.asarray(T_EF_K_init)), np.broadcast_to(electrodes_EF, (len(frames),)
                                                                                 + electrodes_EF.shape))
    radius = bounding_sphere(electrodes_EF, s.crop_margin_mm)[1]
    jobs = [(int(f), np.asarray(T), el_K[j].mean(0)) for j, (f, T) in enumerate(zip(frames, T_EF_K_init))]
    bar = tqdm(total=len(jobs), desc=desc, unit="frame", disable=not progress, mininterval=1.0)
    results: list[Registration] = []
    if workers <= 1 or len(jobs) < 8:
        _init_worker(model, session.camera)
        for k in range(0, len(jobs), 16):
            results += _register_frames(session, jobs[k:k + 16], electrodes_EF, s, radius)
            bar.update(len(jobs[k:k + 16]))
    else:
        chunk = max(4, min(32, len(jobs) // (4 * workers)))
        with ProcessPoolExecutor(workers, mp_context=get_context("spawn"), initializer=_init_worker,
                                 initargs=(model, session.camera, 1)) as pool:
            futures = [pool.submit(_register_frames, session, jobs[k:k + chunk], electrodes_EF, s, radius)
                       for k in range(0, len(jobs), chunk)]
            for fu in futures:
                part = fu.result()
                results += part
                bar.update(len(part))
    bar.close()
    return results


# --- the fused model ------------------------------------------------------------------------

def _undistort_maps(camera: PinholeCamera):
    import cv2

    return cv2.initUndistortRectifyMap(camera.K, camera.dist_coeffs, None, camera.K, (camera.width, camera.height),
                                       cv2.CV_32FC1)


def facing(points: np.ndarray, min_cos: float, step: int = 2) -> np.ndarray:
    """Pixels of an organized cloud (h, w, 3; NaN or 0 depth: none) whose surface faces the camera:
    the cosine between the surface normal (the cross product of the neighbours ``step`` pixels away
    along the row and the column) and the line of sight at least ``min_cos``. Depth is noisiest, and
    a fusion erodes a surface most, where it is seen at a grazing angle."""
    P = np.where(np.isfinite(points) & (points[..., 2:3] > 0), points, np.nan)
    du = np.full_like(P, np.nan)
    dv = np.full_like(P, np.nan)
    du[:, step:-step] = P[:, 2 * step:] - P[:, : -2 * step]
    dv[step:-step] = P[2 * step:] - P[: -2 * step]
    n = np.cross(du, dv)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos = np.abs(np.sum(n * P, axis=-1)) / (np.linalg.norm(n, axis=-1) * np.linalg.norm(P, axis=-1))
    return np.nan_to_num(cos, nan=0.0) >= min_cos


def fuse_model(frames_data, T_EF_K: np.ndarray, centers_K: np.ndarray, radius_mm: float, camera: RGBDCamera,
               f: FuseSettings) -> PhantomModel:
    """A TSDF fusion (Open3D's UniformTSDFVolume, colored) of frames at their poses ``T_EF_K`` (F, 4, 4),
    each cropped to the sphere around its ``centers_K`` (F, 3); ``frames_data(j) -> (depth, color)`` (color
    None: the surface black).
    Depth and registered color are first undistorted to a pinhole image (nearest neighbour, so no depth
    is blended across an edge), since the integration knows no lens distortion. Returns the surface's
    points, voxel-averaged to ``model_voxel_mm``, with normals and colors, in EF."""
    import cv2
    import open3d as o3d

    cam = camera.depth
    mx, my = _undistort_maps(cam)
    intr = o3d.camera.PinholeCameraIntrinsic(cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy)
    # a uniform grid over the crop sphere in EF (Open3D 0.20's ScalableTSDFVolume extracts no surface here)
    c_EF = np.mean([geo.transform_points(T_EF_K[j], centers_K[j]) for j in range(len(T_EF_K))], axis=0)
    res = int(np.ceil(2.0 * radius_mm / f.voxel_mm))
    vol = o3d.pipelines.integration.UniformTSDFVolume(
        length=res * f.voxel_mm, resolution=res, sdf_trunc=f.sdf_trunc_mm,
        color_type=o3d.pipelines.integration.TSDFVolumeColorType.RGB8, origin=(c_EF - radius_mm).reshape(3, 1))
    for j in range(len(T_EF_K)):
        depth, color = frames_data(j)
        win = crop_window(cam, centers_K[j], radius_mm)
        if win is None:
            continue
        z = np.zeros(cam.shape, np.float32)
        pts = cam.pixel_rays[win] * np.asarray(depth, dtype=float)[win][..., None]
        inside = (np.asarray(depth)[win] > 0) & (np.sum((pts - centers_K[j]) ** 2, axis=-1) < radius_mm**2)
        if f.min_cos > 0:  # not where the surface is seen at a grazing angle
            inside &= facing(pts, f.min_cos)
        z[win] = np.where(inside, np.asarray(depth, np.float32)[win], 0)
        rgb = np.zeros(cam.shape + (3,), np.uint8)
        if color is not None:  # None: a fusion whose colours nothing reads (no colored ICP), no image decoded
            rgb[win] = register_color_to_depth(color, depth, camera, window=win)[..., ::-1]
        z = cv2.remap(z, mx, my, cv2.INTER_NEAREST)
        rgb = cv2.remap(rgb, mx, my, cv2.INTER_NEAREST)
        img = o3d.geometry.RGBDImage.create_from_color_and_depth(
            o3d.geometry.Image(np.ascontiguousarray(rgb)), o3d.geometry.Image(z), depth_scale=1.0,
            depth_trunc=1e5, convert_rgb_to_intensity=False)
        vol.integrate(img, intr, geo.inv(T_EF_K[j]))  # extrinsic: world (EF) to camera (K)
    pc = vol.extract_point_cloud()
    pc = pc.voxel_down_sample(f.model_voxel_mm)
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=3.0 * f.model_voxel_mm, max_nn=30))
    # outwards: away from the centroid of the (convex-ish) head surface seen
    p = np.asarray(pc.points)
    n = np.asarray(pc.normals)
    flip = np.sum(n * (p - p.mean(0)), axis=1) < 0
    n[flip] *= -1
    pc.normals = o3d.utility.Vector3dVector(n)
    return PhantomModel.from_o3d(pc, "fused")


# --- what the registrations say of the calibration ------------------------------------------

def solve_T_R_K(T_R_EF: np.ndarray, T_M_K: np.ndarray, iterations: int = 100) -> tuple[np.ndarray, np.ndarray]:
    """The camera pose ``T_R_K`` again, from registered poses alone: ``T_R_K T_K_M^j = T_R_EF^j T_EF_M``
    (the form ``Y A_j = B_j X``: the model M rides on the flange at an unknown ``X = T_EF_M``).
    The rotations by alternating least squares (each a mean projected onto SO(3)); then the two
    translations together, linear: ``t_Y - R_B_j t_X = t_B_j - R_Y t_A_j`` for every j.
    ``T_R_EF`` (F, 4, 4) the robot's poses, ``T_M_K`` (F, 4, 4) the refined ones. Returns (T_R_K, T_EF_M)."""
    A = geo.inv(np.asarray(T_M_K, dtype=float))  # T_K_M^j
    B = np.asarray(T_R_EF, dtype=float)
    RA, RB = A[:, :3, :3], B[:, :3, :3]
    RX = np.eye(3)
    for _ in range(iterations):
        RY = geo.project_to_so3(np.einsum("fij,jk,flk->il", RB, RX, RA))  # mean of R_B R_X R_A^T
        RX = geo.project_to_so3(np.einsum("fji,jk,fkl->il", RB, RY, RA))  # mean of R_B^T R_Y R_A
    n = len(A)
    M = np.zeros((3 * n, 6))
    M[:, :3] = np.tile(np.eye(3), (n, 1))
    M[:, 3:] = -RB.reshape(3 * n, 3)
    rhs = (B[:, :3, 3] - A[:, :3, 3] @ RY.T).reshape(-1)
    t = np.linalg.lstsq(M, rhs, rcond=None)[0]
    return geo.make_T(RY, t[:3]), geo.make_T(RX, t[3:])


def transform_difference(T_a: np.ndarray, T_b: np.ndarray, at: np.ndarray) -> tuple[float, float]:
    """How far two poses of a camera disagree where it matters: the displacement (mm) of the point ``at``
    (its own frame's coordinates under ``T_a``) and the rotation between them (deg)."""
    p = geo.transform_points(geo.inv(T_a), at)
    d = float(np.linalg.norm(geo.transform_points(T_b, p) - at))
    return d, float(geo.rotation_angle_deg(T_a[:3, :3].T @ T_b[:3, :3]))
