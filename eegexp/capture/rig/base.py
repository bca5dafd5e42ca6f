"""The interfaces every rig backend implements.

Units: mm and 4x4 transforms (``T_R_EF``: flange in robot base). A hardware backend converts
from the robot's own units (UR: metres, rotation vectors) inside the backend and nowhere else.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass

import numpy as np

from ...core.camera import RGBDCamera


@dataclass
class Frame:
    """One RGB-D frame as the camera gives it: color (H_c, W_c, 3) uint8 RGB, depth (H_d, W_d) uint16 mm."""

    color: np.ndarray
    depth: np.ndarray
    t_color: float  # seconds since the session's clock started
    t_depth: float


class Robot(abc.ABC):
    @abc.abstractmethod
    def move_to(self, T_R_EF: np.ndarray) -> None:
        """Move the flange to ``T_R_EF`` (mm) and return once the robot has settled."""

    @abc.abstractmethod
    def get_pose(self) -> tuple[np.ndarray, float]:
        """The flange pose the robot reports, ``T_R_EF`` (mm), and its timestamp (s)."""

    def current_pose(self) -> np.ndarray | None:
        """Where the flange stands now, before the first move (``T_R_EF``, mm): checked against the
        safety envelope with the move to the plan's first pose. None only for a robot that stands
        nowhere until told (the simulator, a replay)."""
        return self.get_pose()[0]

    def stop(self) -> None:
        """Stop any motion now."""

    def close(self) -> None:
        """Release the connection."""


class Camera(abc.ABC):
    model: RGBDCamera

    @abc.abstractmethod
    def grab(self) -> Frame:
        """The next color and depth frame."""

    def close(self) -> None:
        """Release the device."""


class Rig:
    """A robot and a camera used together for one capture session."""

    backend = "abstract"
    reproducible = False  # True where a frame can be re-made exactly (the simulator)

    def __init__(self, robot: Robot, camera: Camera):
        self.robot = robot
        self.camera = camera

    def prepare(self, frame_index: int) -> None:
        """Called before each frame. The simulator seeds its noise per frame here, so that a
        resumed capture is identical to an uninterrupted one; hardware has nothing to do."""

    def truth(self) -> dict | None:
        """Ground truth of the current frame (simulator only), else None."""
        return None

    def truth_static(self) -> dict | None:
        """Ground truth that holds for the whole session (simulator only), else None."""
        return None

    def code_fingerprint(self) -> str | None:
        """A hash of the code that makes the frames, where it decides them (the simulator)."""
        return None

    def info(self) -> dict:
        """What rig.json records about this backend."""
        return {"backend": self.backend}

    def close(self) -> None:
        # stop first: whatever else fails, the robot must not keep moving
        try:
            self.robot.stop()
        finally:
            try:
                self.robot.close()
            finally:
                self.camera.close()
