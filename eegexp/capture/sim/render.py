"""Ray-cast rendering of the simulated Kinect: a depth sensor and a color sensor.

The object (head or checkerboard) is built once into an Open3D ``RaycastingScene`` in its
own frame; each frame moves the camera rays into that frame instead of rebuilding the
scene. A wall behind the rig (a plane fixed in K) is intersected analytically. Rays are
``(x, y, 1)`` in the camera frame, so the hit distance is the z-depth directly (mm).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import open3d as o3d

from ...core import geometry as geo
from ...core.camera import PinholeCamera
from .phantom import SceneMesh

PART_WALL = -1
PART_NONE = -2


@dataclass
class Hits:
    """Per-pixel results (H, W): z-depth (mm, inf = nothing), part id, albedo (H, W, 3) and
    |cos| of the angle between the pixel's ray and the surface normal."""

    z: np.ndarray
    part: np.ndarray
    albedo: np.ndarray
    cos: np.ndarray

    def copy(self) -> Hits:
        return Hits(self.z.copy(), self.part.copy(), self.albedo.copy(), self.cos.copy())


class RayCaster:
    """Casts camera rays against one object mesh (in its frame O) plus a wall plane fixed in K.

    The wall is static for a fixed camera, so its image is computed once per camera pose and
    only the object's region of interest (its projected bounding box) is ray-cast per frame.
    """

    def __init__(self, mesh: SceneMesh, wall_distance_mm: float, wall_albedo: np.ndarray):
        self.mesh = mesh
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(
            o3d.core.Tensor(mesh.vertices.astype(np.float32)), o3d.core.Tensor(mesh.triangles.astype(np.uint32))
        )
        lo, hi = mesh.vertices.min(0), mesh.vertices.max(0)
        self.box_O = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        self.wall_distance = float(wall_distance_mm)
        self.wall_albedo = np.asarray(wall_albedo, dtype=np.float32)
        self._background: dict = {}

    def background(self, camera: PinholeCamera, T_K_cam: np.ndarray) -> Hits:
        """What ``camera`` at ``T_K_cam`` sees without the object: the wall (plane z_K = D), cached."""
        key = (id(camera), np.asarray(T_K_cam).tobytes())
        if key not in self._background:
            rays = camera.pixel_rays.reshape(-1, 3)
            n_cam = T_K_cam[:3, :3].T @ np.array([0.0, 0.0, 1.0])
            denom = rays @ n_cam
            with np.errstate(divide="ignore", invalid="ignore"):
                t = (self.wall_distance - T_K_cam[2, 3]) / denom
            hit = (denom > 1e-9) & (t > 0)
            cos = np.abs(denom) / np.linalg.norm(rays, axis=1)
            shape = camera.shape
            albedo = np.where(hit[:, None], self.wall_albedo[None, :], 0.0).astype(np.float32)
            self._background[key] = Hits(
                z=np.where(hit, t, np.inf).reshape(shape).astype(np.float32),
                part=np.where(hit, PART_WALL, PART_NONE).reshape(shape).astype(np.int32),
                albedo=albedo.reshape(shape + (3,)),
                cos=cos.reshape(shape).astype(np.float32),
            )
        return self._background[key]

    def roi(self, camera: PinholeCamera, T_O_cam: np.ndarray) -> tuple[slice, slice] | None:
        """Pixel rows and columns that can see the object (its bounding box, padded); None if none."""
        corners = geo.transform_points(geo.inv(T_O_cam), self.box_O)
        if np.any(corners[:, 2] <= 1.0):
            return slice(0, camera.height), slice(0, camera.width)  # the camera is inside the box
        uv = camera.project(corners)
        lo, hi = uv.min(0), uv.max(0)
        pad = 0.05 * (hi - lo) + 3.0  # distortion can bow the box's edges past its corners
        u0, v0 = np.floor(lo - pad).astype(int)
        u1, v1 = np.ceil(hi + pad).astype(int) + 1
        u0, v0 = max(u0, 0), max(v0, 0)
        u1, v1 = min(u1, camera.width), min(v1, camera.height)
        if u0 >= u1 or v0 >= v1:
            return None
        return slice(v0, v1), slice(u0, u1)

    def cast(self, camera: PinholeCamera, T_O_cam: np.ndarray, T_K_cam: np.ndarray) -> Hits:
        """Render ``camera`` posed at ``T_O_cam`` (object frame) and ``T_K_cam`` (depth frame)."""
        out = self.background(camera, T_K_cam).copy()
        roi = self.roi(camera, T_O_cam)
        if roi is None:
            return out
        rays = camera.pixel_rays[roi].reshape(-1, 3)
        R = T_O_cam[:3, :3]
        d_O = rays @ R.T
        o_O = np.broadcast_to(T_O_cam[:3, 3], d_O.shape)
        # float32 rays around 1 m keep ~1e-4 mm precision, far below sensor noise
        res = self.scene.cast_rays(o3d.core.Tensor(np.concatenate([o_O, d_O], axis=1).astype(np.float32)))
        t_obj = res["t_hit"].numpy()
        z_roi = out.z[roi].reshape(-1)
        use = np.isfinite(t_obj) & (t_obj <= z_roi)
        idx = np.flatnonzero(use)
        if idx.size == 0:
            return out
        tri = res["primitive_ids"].numpy()[idx].astype(np.int64)
        uv = res["primitive_uvs"].numpy()[idx]
        w = np.c_[1.0 - uv.sum(1), uv]
        nO = np.einsum("nk,nkj->nj", w, self.mesh.normals[self.mesh.triangles[tri]])
        r = rays[idx]
        cos = np.abs(np.sum(nO * (r @ R.T), axis=1)) / (np.linalg.norm(nO, axis=1) * np.linalg.norm(r, axis=1))
        for arr, values in ((out.z, t_obj[idx]), (out.part, self.mesh.part[tri]), (out.cos, cos),
                            (out.albedo, self.mesh.albedo[tri])):
            block = arr[roi]  # a view: write through it pixel by pixel of the ROI
            flat = block.reshape((-1,) + arr.shape[2:])  # a copy (the view is not contiguous)
            flat[idx] = values
            block[...] = flat.reshape(block.shape)
        return out

    def first_hit(self, origins_O: np.ndarray, targets_O: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distance to the first object hit from each origin towards each target, and the hit part (-2: none)."""
        d = targets_O - origins_O
        d = d / np.linalg.norm(d, axis=1, keepdims=True)
        res = self.scene.cast_rays(o3d.core.Tensor(np.c_[origins_O, d].astype(np.float32)))
        t = res["t_hit"].numpy().astype(float)
        prim = res["primitive_ids"].numpy()
        part = np.where(np.isfinite(t), self.mesh.part[np.minimum(prim, len(self.mesh.part) - 1)], PART_NONE)
        return t, part


def depth_sensor(hits: Hits, camera: PinholeCamera, cfg, rng: np.random.Generator) -> np.ndarray:
    """Kinect-like depth measurement (uint16 mm, 0 = none) from ray hits.

    Axial noise ``base + k (z / 1 m)^2`` that grows at grazing angles, a constant bias,
    dropouts at grazing angles and outside the range, and flying or removed pixels at
    depth edges (mixtures of the two surfaces, as a time-of-flight pixel sees them).
    """
    H, W = camera.shape
    finite = np.isfinite(hits.z)
    zf = np.where(finite, hits.z, 10_000.0).astype(np.float32)
    cos = hits.cos
    sigma = (cfg.depth_noise_base_mm + cfg.depth_noise_mm_at_1m * (zf / 1000.0) ** 2) / np.sqrt(np.maximum(cos, 0.25))
    z = zf + np.float32(cfg.depth_bias_mm) + sigma * rng.standard_normal((H, W), dtype=np.float32)

    # depth edges: Kinect removes most mixed pixels, the rest fly between the surfaces
    k = np.ones((3, 3), np.uint8)
    zmax = cv2.dilate(zf, k)
    zmin = cv2.erode(zf, k)
    edge = (zmax - zmin) > cfg.edge_threshold_mm
    r = rng.random((H, W))
    fly = edge & (r < cfg.flying_pixel_fraction)
    w = rng.random((H, W)).astype(np.float32)
    z = np.where(fly, w * zmin + (1 - w) * zmax, z)
    drop = edge & ~fly
    # grazing angles: the return gets weak, more so the flatter the angle
    p_graze = np.clip(1.0 - cos / cfg.grazing_cos, 0.0, 1.0)
    drop |= rng.random((H, W)) < np.maximum(p_graze, cfg.dropout_fraction)
    drop |= ~finite | (z < cfg.min_range_mm) | (z > cfg.max_range_mm)
    z = np.where(drop, 0.0, np.rint(z))
    return np.clip(z, 0, 65535).astype(np.uint16)


def color_sensor(hits: Hits, camera: PinholeCamera, cfg, rng: np.random.Generator) -> np.ndarray:
    """8-bit RGB image: Lambertian shading under a light at the camera, ambient light, blur and sensor noise."""
    shade = np.float32(255.0) * (np.float32(cfg.ambient) + np.float32(cfg.diffuse) * hits.cos)
    img = hits.albedo * shade[..., None]
    if cfg.color_blur_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), cfg.color_blur_px)
    if cfg.color_noise > 0:
        # OpenCV's generator is ~3x faster than numpy's here; seeded from the frame's RNG
        noise = np.empty((img.shape[0], img.shape[1] * 3), np.float32)
        cv2.setRNGSeed(int(rng.integers(2**31 - 1)))
        cv2.randn(noise, 0.0, float(cfg.color_noise))
        img += noise.reshape(img.shape)
    cv2.max(img, 0.0, dst=img)
    return cv2.convertScaleAbs(img)  # rounds and saturates to 0..255


def electrode_truth(
    caster: RayCaster,
    camera: PinholeCamera,
    T_K_O: np.ndarray,
    electrodes_O: np.ndarray,
    normals_O: np.ndarray,
    part_ids: np.ndarray,
    tolerance_mm: float = 1.0,
) -> dict:
    """True electrode positions in K (mm), their depth-image pixels, and visibility.

    Visible: inside the image, facing the camera, and the first surface along the line of
    sight is the electrode itself (within ``tolerance_mm`` of its apex). ``cos_view``: cosine
    of the angle between the scalp normal under the electrode and the line of sight.
    """
    p_K = geo.transform_points(T_K_O, electrodes_O)
    uv = camera.project(p_K)
    T_O_K = geo.inv(T_K_O)
    origin_O = np.broadcast_to(T_O_K[:3, 3], electrodes_O.shape)
    dist, part = caster.first_hit(origin_O, electrodes_O)
    expected = np.linalg.norm(electrodes_O - origin_O, axis=1)
    n_K = normals_O @ T_K_O[:3, :3].T
    cos_view = np.sum(n_K * -p_K, axis=1) / np.linalg.norm(p_K, axis=1)
    facing = cos_view > 0
    in_img = (uv[:, 0] >= -0.5) & (uv[:, 0] < camera.width - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] < camera.height - 0.5)
    unoccluded = (part == part_ids) | (np.abs(dist - expected) < tolerance_mm)
    return {"points_K": p_K, "pixels": uv, "visible": in_img & facing & unoccluded, "cos_view": cos_view}
