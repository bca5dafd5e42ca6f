"""The data the algorithms take, in place of the files they come from: a capture session as arrays and
image loaders (:class:`SessionFrames`), and the phantom's surface model (:class:`PhantomModel`). The
artifact readers make them (``eegexp.artifacts.capture.session_frames``); an algorithm never opens a file.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pandas as pd

from . import geometry as geo
from .camera import RGBDCamera
from .errors import ArtifactError

COORDS = {"2d": ["u", "v"], "3d": ["x", "y", "z"]}  # a target's coordinates: pixels, or mm in K
UNITS = {"2d": "px", "3d": "mm"}
FIDUCIALS = ("NAS", "LPA", "RPA")  # nasion, left and right preauricular points: MNE's head frame
POSE_NAMES = ("x", "y", "z", "rx", "ry", "rz")  # a pose's six numbers in a table: position (mm), rotation vector (rad)


def table_poses(table: pd.DataFrame, prefix: str = "") -> np.ndarray:
    """The poses (F, 4, 4) of a table's six pose columns (``prefix`` + :data:`POSE_NAMES`: mm, rotation
    vectors)."""
    return geo.pose_to_T(table[[prefix + c for c in POSE_NAMES]].to_numpy(dtype=float))


def electrode_index(names: list[str]) -> list[int]:
    """The positions in ``names`` (a dataset's or a model's targets) of the electrodes: all but the fiducials,
    which a model may learn beside them (``labels.fiducials``) but Table 1 does not count."""
    return [i for i, n in enumerate(names) if n not in FIDUCIALS]


def to_array(df: pd.DataFrame, frames: np.ndarray, names: list[str], cols: list[str]) -> np.ndarray:
    """(frames, N, k) array from a long table (frame, electrode, cols...); NaN where a row is missing."""
    out = np.full((len(frames), len(names), len(cols)), np.nan)
    fi = {f: i for i, f in enumerate(frames)}
    ei = {n: j for j, n in enumerate(names)}
    sub = df[df["frame"].isin(fi) & df["electrode"].isin(ei)]
    out[sub["frame"].map(fi).to_numpy(), sub["electrode"].map(ei).to_numpy()] = sub[cols].to_numpy(dtype=float)
    return out


@dataclass(frozen=True)
class SessionFrames:
    """A capture session as the algorithms see it: its frames (ids, flange poses, mm), its cameras, and
    each frame's images on demand. The loaders are picklable callables of a frame id (the artifact
    readers bound to the session's folder), so worker processes load their own frames."""

    name: str
    frames: np.ndarray  # (F,) frame ids, increasing
    poses: np.ndarray  # (F, 6) the flange poses as on disk: x, y, z (mm), rotation vector (rad)
    camera: RGBDCamera
    load_depth: Callable[[int], np.ndarray]  # uint16 mm (H, W), 0 = no measurement
    load_color: Callable[[int], np.ndarray]  # uint8 RGB (H, W, 3)
    describe: Callable[[int], str]  # a frame's depth image, as a message names it

    @functools.cached_property
    def T_R_EF(self) -> np.ndarray:
        """The flange poses (F, 4, 4), made on first use (rotations need scipy, which a stage that reads
        only the images never imports)."""
        return geo.pose_to_T(self.poses)

    def pose_of(self, frame: int, where: str) -> np.ndarray:
        """``T_R_EF`` (4, 4) of one frame; a frame the session lacks is an error naming ``where``."""
        hit = np.flatnonzero(self.frames == int(frame))
        if not len(hit):
            raise ArtifactError(f"{where}: frame {int(frame)} is not in the session")
        return geo.pose_to_T(self.poses[hit[0]])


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
