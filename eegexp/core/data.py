"""The data the algorithms take, in place of the files they come from: a capture session as arrays and
image loaders (:class:`SessionFrames`), and the phantom's surface model (:class:`PhantomModel`). The
artifact readers make them (``eegexp.artifacts.capture.session_frames``); an algorithm never opens a file.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .camera import RGBDCamera
from .errors import ArtifactError


@dataclass(frozen=True)
class SessionFrames:
    """A capture session as the algorithms see it: its frames (ids, flange poses ``T_R_EF`` (F, 4, 4), mm),
    its cameras, and each frame's images on demand. The loaders are picklable callables of a frame id
    (the artifact readers bound to the session's folder), so worker processes load their own frames."""

    name: str
    frames: np.ndarray  # (F,) frame ids, increasing
    T_R_EF: np.ndarray  # (F, 4, 4)
    camera: RGBDCamera
    load_depth: Callable[[int], np.ndarray]  # uint16 mm (H, W), 0 = no measurement
    load_color: Callable[[int], np.ndarray]  # uint8 RGB (H, W, 3)
    describe: Callable[[int], str]  # a frame's depth image, as a message names it

    def pose_of(self, frame: int, where: str) -> np.ndarray:
        """``T_R_EF`` (4, 4) of one frame; a frame the session lacks is an error naming ``where``."""
        hit = np.flatnonzero(self.frames == int(frame))
        if not len(hit):
            raise ArtifactError(f"{where}: frame {int(frame)} is not in the session")
        return self.T_R_EF[hit[0]]


@dataclass
class PhantomModel:
    """A surface model of the phantom in its own frame (EF as the calibration sees it; mm):
    points, unit normals, RGB colors in [0, 1]."""

    points: np.ndarray
    normals: np.ndarray
    colors: np.ndarray
    kind: str = "reference"  # reference (one frame's cloud) or fused (TSDF)

    def o3d(self):
        import open3d as o3d

        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(self.points))
        pc.normals = o3d.utility.Vector3dVector(self.normals)
        pc.colors = o3d.utility.Vector3dVector(self.colors)
        return pc

    @classmethod
    def from_o3d(cls, pc, kind: str) -> PhantomModel:
        return cls(np.asarray(pc.points).copy(), np.asarray(pc.normals).copy(), np.asarray(pc.colors).copy(), kind)
