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


# linear sRGB from CIE XYZ (IEC 61966-2-1)
_XYZ_TO_SRGB = np.array([[3.2406, -1.5372, -0.4986], [-0.9689, 1.8758, 0.0415], [0.0557, -0.2040, 1.0570]])


def _planckian_xy(t: float) -> tuple[float, float]:
    """CIE 1931 chromaticity of a black body at ``t`` kelvin, 1667-25000 K (the cubic splines of Kim et al.,
    US patent 7024034, as in the Wikipedia article on the Planckian locus)."""
    if not 1667.0 <= t <= 25000.0:
        raise ValueError(f"colour temperature {t} K is outside 1667-25000 K")
    if t <= 4000.0:
        x = -266.1239e6 / t**3 - 234.3589e3 / t**2 + 877.6956 / t + 0.179910
    else:
        x = -3025.8469e6 / t**3 + 2107.0379e3 / t**2 + 222.6347 / t + 0.240390
    if t <= 2222.0:
        y = -1.1063814 * x**3 - 1.34811020 * x**2 + 2.18555832 * x - 0.20219683
    elif t <= 4000.0:
        y = -0.9549476 * x**3 - 1.37418593 * x**2 + 2.09137015 * x - 0.16748867
    else:
        y = 3.0817580 * x**3 - 5.87338670 * x**2 + 3.75112997 * x - 0.37001483
    return x, y


def light_rgb(temperature_k: float | None) -> np.ndarray:
    """The per-channel gain (linear RGB) of a light of a black body's colour at the same brightness (CIE Y)
    as white: (1, 1, 1) at 6504 K, D65's temperature, and for ``None``; warmer is redder."""
    if temperature_k is None:
        return np.ones(3, np.float32)

    def rgb(t):
        x, y = _planckian_xy(t)
        return _XYZ_TO_SRGB @ np.array([x / y, 1.0, (1.0 - x - y) / y])

    return np.clip(rgb(float(temperature_k)) / rgb(6504.0), 0.0, None).astype(np.float32)


class WallPaint:
    """The wall's albedo at a point of its plane (x, y of K, mm): flat, or ``rig.sim.scene.wall_texture``'s
    smooth noise or rectangles, drawn from its own seed so that the wall is the same in every frame."""

    def __init__(self, color: np.ndarray, texture=None):
        self.color = np.asarray(color, np.float32)
        self.texture = texture
        if texture is None:
            return
        rng = np.random.default_rng([int(texture.seed), 7])
        self.cell = float(texture.scale_mm)
        self.extent = 4000.0  # mm either side of the optical axis: wider than any camera sees at the wall
        if texture.kind == "noise":
            n = int(np.ceil(2 * self.extent / self.cell)) + 2
            self.grid = 1.0 + float(texture.contrast) * rng.uniform(-1.0, 1.0, (n, n)).astype(np.float32)
        else:  # clutter: rectangles painted over each other, a few per square metre
            k = int(round(6.0 * (2 * self.extent / 1000.0) ** 2 * (250.0 / self.cell) ** 2))
            self.rects = np.c_[rng.uniform(-self.extent, self.extent, (k, 2)),
                               self.cell * rng.uniform(0.3, 1.6, (k, 2))]
            self.rect_colors = rng.uniform(0.08, 0.92, (k, 3)).astype(np.float32)

    def albedo(self, xy: np.ndarray) -> np.ndarray:
        """(n, 3) albedo in [0, 1] at the wall points ``xy`` (n, 2)."""
        out = np.broadcast_to(self.color, (len(xy), 3)).copy()
        if self.texture is None:
            return out
        if self.texture.kind == "noise":  # the cells' brightness, bilinear between cell centres
            g = np.clip((xy + self.extent) / self.cell, 0.0, self.grid.shape[0] - 1.001)
            i, f = np.floor(g).astype(int), (g - np.floor(g)).astype(np.float32)
            v = ((1 - f[:, 0]) * (1 - f[:, 1]) * self.grid[i[:, 1], i[:, 0]]
                 + f[:, 0] * (1 - f[:, 1]) * self.grid[i[:, 1], i[:, 0] + 1]
                 + (1 - f[:, 0]) * f[:, 1] * self.grid[i[:, 1] + 1, i[:, 0]]
                 + f[:, 0] * f[:, 1] * self.grid[i[:, 1] + 1, i[:, 0] + 1])
            return np.clip(out * v[:, None], 0.0, 1.0)
        lo, hi = xy.min(0), xy.max(0)
        for (cx, cy, w, h), c in zip(self.rects, self.rect_colors):
            if cx + w / 2 < lo[0] or cx - w / 2 > hi[0] or cy + h / 2 < lo[1] or cy - h / 2 > hi[1]:
                continue  # not in view
            inside = (np.abs(xy[:, 0] - cx) <= w / 2) & (np.abs(xy[:, 1] - cy) <= h / 2)
            out[inside] = c
        return out


class RayCaster:
    """Casts camera rays against one object mesh (in its frame O) plus a wall plane fixed in K.

    The wall is static for a fixed camera, so its image is computed once per camera pose and
    only the object's region of interest (its projected bounding box) is ray-cast per frame.
    """

    def __init__(self, mesh: SceneMesh, wall_distance_mm: float, wall: WallPaint):
        self.mesh = mesh
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(
            o3d.core.Tensor(mesh.vertices.astype(np.float32)), o3d.core.Tensor(mesh.triangles.astype(np.uint32))
        )
        lo, hi = mesh.vertices.min(0), mesh.vertices.max(0)
        self.box_O = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        self.wall_distance = float(wall_distance_mm)
        self.wall = wall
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
            albedo = np.zeros((len(rays), 3), np.float32)
            p_K = (T_K_cam[:3, :3] @ (rays[hit] * t[hit, None]).T).T + T_K_cam[:3, 3]
            albedo[hit] = self.wall.albedo(p_K[:, :2])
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
    """8-bit RGB image: Lambertian shading under a light at the camera, ambient light (both of the light's
    colour, ``cfg.light_temperature_k``), blur and sensor noise."""
    shade = np.float32(255.0) * (np.float32(cfg.ambient) + np.float32(cfg.diffuse) * hits.cos)
    img = hits.albedo * shade[..., None]
    if cfg.get("light_temperature_k") is not None:
        img *= light_rgb(cfg.light_temperature_k)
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
