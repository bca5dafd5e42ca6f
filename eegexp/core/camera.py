"""Pinhole cameras with lens distortion, the Kinect V2 and RealSense D435 presets, and color-to-depth registration.

Pixels: ``u`` is the column, ``v`` the row, the origin is the top-left pixel's centre
(OpenCV's convention). Camera frames are optical frames: z forward, x right, y down.
Depth images are z in mm (the sensor convention), 0 = no measurement. The depth camera's
frame is ``K``, the color camera's ``C``; ``T_K_C`` maps color-camera points into K.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import cv2
import numpy as np

from . import geometry as geo
from .errors import ArtifactError


@dataclass(frozen=True, eq=False)
class PinholeCamera:
    """Intrinsics (px) and OpenCV distortion ``(k1, k2, p1, p2, k3)`` of one camera."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    dist: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)

    @property
    def K(self) -> np.ndarray:
        """3x3 intrinsic matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def dist_coeffs(self) -> np.ndarray:
        return np.asarray(self.dist, dtype=float)

    @property
    def shape(self) -> tuple[int, int]:
        """Image shape (rows, columns)."""
        return (self.height, self.width)

    def distort(self, xy: np.ndarray) -> np.ndarray:
        """Apply the Brown-Conrady model to normalized coordinates (..., 2)."""
        k1, k2, p1, p2, k3 = self.dist
        x, y = xy[..., 0], xy[..., 1]
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        return np.stack([xd, yd], axis=-1)

    def project(self, points: np.ndarray) -> np.ndarray:
        """Project points (..., 3) in this camera's frame (mm) to pixels (..., 2); NaN behind the camera."""
        p = np.asarray(points, dtype=float)
        z = p[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = p[..., :2] / z[..., None]
        xy = self.distort(xy)
        uv = np.stack([self.fx * xy[..., 0] + self.cx, self.fy * xy[..., 1] + self.cy], axis=-1)
        uv[z <= 0] = np.nan
        return uv

    def undistort_pixels(self, uv: np.ndarray) -> np.ndarray:
        """Pixels (..., 2) to undistorted normalized coordinates (..., 2) (the ray ``(x, y, 1)``)."""
        uv = np.asarray(uv, dtype=float)
        flat = uv.reshape(-1, 1, 2)
        if not np.any(self.dist_coeffs):
            xy = (flat[:, 0] - [self.cx, self.cy]) / [self.fx, self.fy]
            return xy.reshape(uv.shape)
        # iterate to convergence: OpenCV's default 5 iterations leave visible error at Kinect corners
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)
        xy = cv2.undistortPoints(flat, self.K, self.dist_coeffs, None, None, None, crit)
        return xy.reshape(uv.shape)

    @cached_property
    def pixel_rays(self) -> np.ndarray:
        """Per-pixel rays ``(x, y, 1)`` (H, W, 3): a point at depth z on pixel (v, u) is ``z * rays[v, u]``."""
        u, v = np.meshgrid(np.arange(self.width, dtype=float), np.arange(self.height, dtype=float))
        xy = self.undistort_pixels(np.stack([u, v], axis=-1))
        rays = np.concatenate([xy, np.ones(xy.shape[:-1] + (1,))], axis=-1)
        rays.setflags(write=False)
        return rays

    def backproject(self, depth_mm: np.ndarray) -> np.ndarray:
        """Organized point cloud (H, W, 3) in this camera's frame (mm) from a z-depth image; NaN where depth is 0."""
        depth = np.asarray(depth_mm, dtype=float)
        if depth.shape != self.shape:
            raise ArtifactError(f"depth image has shape {depth.shape}, camera expects {self.shape}")
        depth = np.where(depth > 0, depth, np.nan)
        return self.pixel_rays * depth[..., None]

    def backproject_pixels(self, uv: np.ndarray, z_mm: np.ndarray) -> np.ndarray:
        """Points (..., 3) at pixels (..., 2) with z-depth (...) in mm."""
        xy = self.undistort_pixels(uv)
        z = np.asarray(z_mm, dtype=float)[..., None]
        return np.concatenate([xy * z, z], axis=-1)

    def to_dict(self) -> dict:
        return {
            "width": self.width, "height": self.height, "fx": self.fx, "fy": self.fy,
            "cx": self.cx, "cy": self.cy, "dist": list(self.dist),
        }

    @classmethod
    def from_dict(cls, d: dict, where: str = "camera") -> PinholeCamera:
        try:
            return cls(
                width=int(d["width"]), height=int(d["height"]), fx=float(d["fx"]), fy=float(d["fy"]),
                cx=float(d["cx"]), cy=float(d["cy"]), dist=tuple(float(x) for x in d.get("dist", [0.0] * 5)),
            )
        except (KeyError, TypeError, ValueError) as e:
            raise ArtifactError(f"{where}: bad camera intrinsics ({e!r})") from None


@dataclass(frozen=True, eq=False)
class RGBDCamera:
    """A depth camera (frame K) and a color camera (frame C) with their extrinsic ``T_K_C`` (mm)."""

    depth: PinholeCamera
    color: PinholeCamera
    T_K_C: np.ndarray = field(default_factory=lambda: np.eye(4))
    name: str = "rgbd"

    @property
    def T_C_K(self) -> np.ndarray:
        return geo.inv(self.T_K_C)

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "depth": self.depth.to_dict(),
            "color": self.color.to_dict(),
            "T_K_C": np.asarray(self.T_K_C).tolist(),
            "units": "mm",
        }

    @classmethod
    def from_dict(cls, d: dict, where: str = "camera.json") -> RGBDCamera:
        try:
            T = np.asarray(d["T_K_C"], dtype=float)
            geo.check_transform(T, f"{where}: T_K_C")
            return cls(
                depth=PinholeCamera.from_dict(d["depth"], f"{where}: depth"),
                color=PinholeCamera.from_dict(d["color"], f"{where}: color"),
                T_K_C=T,
                name=str(d.get("name", "rgbd")),
            )
        except KeyError as e:
            raise ArtifactError(f"{where}: missing key {e}") from None
        except geo.GeometryError as e:
            raise ArtifactError(str(e)) from None


# Kinect V2 factory values (published specifications and calibrations); libfreenect2's color defaults.
KINECT_V2_DEPTH = PinholeCamera(512, 424, 365.5, 365.5, 254.9, 205.4, (0.091, -0.268, 0.0, 0.0, 0.095))
KINECT_V2_COLOR = PinholeCamera(1920, 1080, 1081.4, 1081.4, 959.5, 539.5)
KINECT_V2_BASELINE_MM = 52.0


def kinect_v2(T_K_C: np.ndarray | None = None) -> RGBDCamera:
    """The Kinect V2 preset: 512x424 depth, 1920x1080 color, color camera 52 mm along K's x axis."""
    if T_K_C is None:
        T_K_C = geo.make_T(t=[KINECT_V2_BASELINE_MM, 0.0, 0.0])
    return RGBDCamera(KINECT_V2_DEPTH, KINECT_V2_COLOR, np.asarray(T_K_C, dtype=float), name="kinect_v2")


# Intel RealSense D435 at 848x480 depth (its best depth mode) and 1280x720 colour, with focal lengths
# within the datasheet's fields of view (depth 87+-3 x 58+-1 deg: 89.8 x 58.8 here; colour 69+-1 x
# 42+-1 deg: 70.1 x 43.1), principal points at the centre, no distortion (the depth stream is rectified);
# the colour camera about 15 mm beside the left imager, K's origin.
REALSENSE_D435_DEPTH = PinholeCamera(848, 480, 426.0, 426.0, 423.5, 239.5)
REALSENSE_D435_COLOR = PinholeCamera(1280, 720, 912.0, 912.0, 639.5, 359.5)
REALSENSE_D435_BASELINE_MM = 15.0


def realsense_d435(T_K_C: np.ndarray | None = None) -> RGBDCamera:
    """The RealSense D435 preset: 848x480 depth, 1280x720 colour, colour camera 15 mm along K's x axis."""
    if T_K_C is None:
        T_K_C = geo.make_T(t=[REALSENSE_D435_BASELINE_MM, 0.0, 0.0])
    return RGBDCamera(REALSENSE_D435_DEPTH, REALSENSE_D435_COLOR, np.asarray(T_K_C, dtype=float),
                      name="realsense_d435")


CAMERA_PRESETS = {"kinect_v2": kinect_v2, "realsense_d435": realsense_d435}


def register_color_to_depth(
    color: np.ndarray,
    depth_mm: np.ndarray,
    camera: RGBDCamera,
    filter_occlusions: bool = True,
    occlusion_tolerance: float = 0.02,
    window: tuple[slice, slice] | None = None,
) -> np.ndarray:
    """Map the color image into the depth frame K, one color sample per depth pixel.

    For each depth pixel: back-project with its depth, transform to C, project with the
    color intrinsics, take the nearest color pixel. No depth, a projection outside the
    color image, or (with ``filter_occlusions``) a point the color camera cannot see
    because a nearer surface covers it (by more than ``occlusion_tolerance`` times its
    depth plus 5 mm, to stay above the sensor noise) gives black, the artifact Kinect
    registrations show. Returns an (H_depth, W_depth, channels) array of the color image's dtype;
    with ``window`` (rows, columns of the depth image) only that window's pixels, registered
    among themselves (a surface outside it hides nothing in it: true of an object against a wall
    behind it, which is what the label refinement registers), as an (h, w, channels) array.
    """
    color = np.asarray(color)
    if color.shape[:2] != camera.color.shape:
        raise ArtifactError(f"color image has shape {color.shape[:2]}, camera expects {camera.color.shape}")
    if window is None:
        points_K = camera.depth.backproject(depth_mm)
    else:
        depth = np.asarray(depth_mm, dtype=float)[window]
        points_K = camera.depth.pixel_rays[window] * np.where(depth > 0, depth, np.nan)[..., None]
    shape = points_K.shape[:2]
    points_C = geo.transform_points(camera.T_C_K, points_K.reshape(-1, 3))
    uv = camera.color.project(points_C)
    ui = np.rint(uv[:, 0])
    vi = np.rint(uv[:, 1])
    ok = np.isfinite(ui) & np.isfinite(vi)
    ok &= (ui >= 0) & (ui < camera.color.width) & (vi >= 0) & (vi < camera.color.height)
    idx = np.flatnonzero(ok)
    ui = ui[idx].astype(np.int64)
    vi = vi[idx].astype(np.int64)
    if filter_occlusions and idx.size:
        # z-buffer on a color grid about one depth pixel wide: a depth pixel whose point lies
        # behind the nearest point that lands in the same cell is hidden from the color camera
        cell = max(1, int(round(camera.color.fx / camera.depth.fx)))
        cw = camera.color.width // cell + 1
        key = (vi // cell) * cw + (ui // cell)
        z = points_C[idx, 2]
        zbuf = np.full((camera.color.height // cell + 1) * cw, np.inf)
        np.minimum.at(zbuf, key, z)
        visible = z <= zbuf[key] * (1.0 + occlusion_tolerance) + 5.0
        idx, ui, vi = idx[visible], ui[visible], vi[visible]
    channels = color.shape[2:] if color.ndim == 3 else ()
    out = np.zeros((shape[0] * shape[1],) + channels, dtype=color.dtype)
    out[idx] = color[vi, ui]
    return out.reshape(shape + channels)
