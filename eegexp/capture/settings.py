"""The settings of a capture (paper 2.1), declared once: the schema of conf/ takes
:class:`CaptureSettings` as the ``capture`` section, so these defaults, the paper's (poses uniform in a
500 x 500 x 300 mm box; 50 calibration, 3000 training and 150 test frames), are the config's; the
capture stage hands the planning and the acquisition instances of them.

Positions are uniform in the workspace box (the robot base R, mm); orientations deviate from the rig's
nominal flange orientation (``rig.limits.orientation``) by up to the session's limits.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

from ..core.settings import setting

TARGETS = ("head", "checkerboard")  # what a session films: the phantom, or the calibration board


@dataclass
class BoxSettings:
    """A box in the robot base R (mm): its centre and its edge lengths."""

    center: list[float] = setting([250.0, 0.0, 150.0], len=3)
    size: list[float] = setting([500.0, 500.0, 300.0], len=3, gt=0)  # the paper's 500 x 500 x 300 mm


@dataclass
class SessionSettings:
    """``capture.sessions.<name>``: one capture session (a session added by an experiment names all three
    of its first keys)."""

    n_frames: int = field(metadata={"ge": 1})
    target: str = field(metadata={"choices": TARGETS})
    orientation_limits_deg: list[float] = field(metadata={"len": 3, "ge": 0, "le": 90})
    start_at_home: bool = False  # frame 0 at the workspace centre, nominal orientation: the frame to annotate
    phantom: Optional[str] = None  # the phantom on the flange (sim: rig.sim.phantoms); null: the rig's one
    reference_session: Optional[str] = None  # whose reference annotation labels it (null: its own)
    # the simulator's appearance shifts filmed in it (rig.sim.domains), applied in order; null: the rig's look
    domains: Optional[list[str]] = None


def _paper_sessions() -> dict[str, SessionSettings]:
    return {
        "calib": SessionSettings(50, "checkerboard", [25.0, 25.0, 35.0]),  # rotation diversity for hand-eye
        "train": SessionSettings(3000, "head", [20.0, 20.0, 30.0], start_at_home=True),
        "test": SessionSettings(150, "head", [20.0, 20.0, 30.0]),
    }


@dataclass
class ContinuousSettings:
    """``capture.continuous`` (``capture.mode=continuous``): frames grabbed while the robot moves."""

    max_pose_gap_s: float = setting(0.02, gt=0)  # a frame farther than this from any logged pose is dropped
    frame_period_s: float = setting(0.1, ge=0)  # grab a frame at most this often


@dataclass
class CaptureSettings:
    """``capture``: the workspace, the sessions, and how frames are taken and stored."""

    workspace: BoxSettings = field(default_factory=BoxSettings)
    sessions: dict[str, SessionSettings] = field(default_factory=_paper_sessions)
    mode: str = setting("stop_and_go", choices=("stop_and_go", "continuous"))  # stop_and_go: move, settle,
    #                                                                  grab; continuous: frames stream while it moves
    continuous: ContinuousSettings = field(default_factory=ContinuousSettings)
    order: str = setting("sampled", choices=("sampled", "short_path"))  # short_path: the sampled poses reordered
    #                                                                  for short moves (real rigs: faster, safer)
    png_compression: int = setting(1, ge=0, le=9)  # 1 is fast and still lossless
