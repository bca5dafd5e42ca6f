"""Hardware and replay backends behind the ``Robot`` / ``Camera`` / ``Rig`` interfaces.

- ``rig.backend=ur``: a UR robot over ur-rtde (``eegexp/capture/rig/ur.py``) with a camera by
  ``rig.camera.device``: ``kinect_v2`` (pylibfreenect2), ``realsense`` (pyrealsense2) or
  ``replay``. The optional libraries are imported only when used; a missing one is a one-line
  error with the install command.
- ``rig.backend=replay``: frames, poses (and, where present, the simulator's truth) recorded
  earlier in the artifact layout, played back, so that a capture made with any tool enters
  the pipeline as if captured now.

Frame timestamps are this computer's monotonic clock at arrival, on the session clock
(seconds since the rig was made), the clock the UR backend maps its poses onto.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np
import pandas as pd

from ...artifacts import capture as cap
from ...artifacts.capture import POSE_COLUMNS
from ...artifacts.layout import CaptureDir
from ...core import geometry as geo
from ...core.camera import CAMERA_PRESETS, PinholeCamera, RGBDCamera
from ...core.errors import ArtifactError
from .base import Camera, Frame, Rig, Robot
from .ur import RigError, URRobot, import_optional

log = logging.getLogger("eegexp.capture.rig")


# --- replay ------------------------------------------------------------------------------------

def replay_session_dir(root: str | Path, session: str) -> Path:
    """The recorded session: ``root/session`` (or ``root`` itself where it is a session folder)."""
    root = Path(root)
    d = root if CaptureDir(root).frames_csv.exists() else root / session
    if not CaptureDir(d).frames_csv.exists():
        raise ArtifactError(f"rig.camera.replay_dir: {d} has no frames.csv (expected {root}/{{calib,train,test}}/ "
                            "or one session folder)")
    return d


class Recording:
    """A session recorded in the artifact layout: frames.csv, frames/*.png, camera.json (and truth/)."""

    def __init__(self, folder: Path):
        self.folder = Path(folder)
        self.dir = CaptureDir(self.folder)
        self.frames = cap.read_frames(self.dir, ["frame", *POSE_COLUMNS])
        if not self.dir.camera_json.exists():
            raise ArtifactError(f"{self.dir.camera_json}: a replayed session needs its camera model (intrinsics, T_K_C)")
        self.model = cap.read_camera(self.dir)
        self.i = -1
        self.truth = self._truth()

    def _truth(self) -> dict | None:
        static = cap.read_truth_static(self.dir)
        if static is None:
            return None
        poses = cap.read_truth_poses(self.dir).set_index("frame")
        el = cap.read_truth_electrodes(self.dir).sort_values(["frame"]) if self.dir.has_truth else None
        return {"static": static, "poses": poses, "electrodes": el}

    def row(self, i: int) -> pd.Series:
        if i >= len(self.frames):
            raise RigError(f"{self.folder}: the recording has {len(self.frames)} frames, frame {i} was asked for")
        return self.frames.iloc[i]

    def plan(self) -> np.ndarray:
        return cap.poses(self.frames)

    def truth_of(self, i: int) -> dict | None:
        if self.truth is None:
            return None
        fr = int(self.row(i)["frame"])
        p = self.truth["poses"].loc[fr]
        out = {"T_R_EF": geo.pose_to_T(p[POSE_COLUMNS].to_numpy(float)),
               "T_K_O": geo.pose_to_T(p[[f"K_{c}" for c in POSE_COLUMNS]].to_numpy(float))}
        el = self.truth["electrodes"]
        if el is not None:
            names = self.truth["static"]["electrode_names"]
            e = el[el["frame"] == fr].set_index("electrode").loc[names]
            out.update(points_K=e[["x", "y", "z"]].to_numpy(float), pixels=e[["u", "v"]].to_numpy(float),
                       visible=e["visible"].to_numpy(bool), cos_view=e["cos_view"].to_numpy(float))
        return out


class ReplayRobot(Robot):
    """Reports the recorded flange poses; a move must go where the recording went (the rig's
    ``prepare`` sets the frame, so a resumed capture replays from where it stopped)."""

    def __init__(self, rec: Recording):
        self.rec = rec

    def move_to(self, T_R_EF: np.ndarray) -> None:
        rec = geo.pose_to_T(self.rec.row(self.rec.i)[POSE_COLUMNS].to_numpy(float))
        if np.linalg.norm(rec[:3, 3] - T_R_EF[:3, 3]) > 1e-3:
            raise RigError(f"{self.rec.folder}: frame {self.rec.i} was recorded at "
                           f"{np.round(rec[:3, 3], 2).tolist()} mm, the plan asks for {np.round(T_R_EF[:3, 3], 2).tolist()}")

    def current_pose(self) -> None:
        return None  # nothing moves: the recording's poses are reported as they were

    def get_pose(self) -> tuple[np.ndarray, float]:
        r = self.rec.row(self.rec.i)
        return geo.pose_to_T(r[POSE_COLUMNS].to_numpy(float)), float(r.get("t_pose", 0.0))


class ReplayCamera(Camera):
    """The recorded frames, in order (with their recorded timestamps where the robot is replayed
    too, else stamped on arrival)."""

    def __init__(self, rec: Recording, clock_t0: float | None = None):
        self.rec = rec
        self.model = rec.model
        self.clock_t0 = clock_t0
        self.i = -1

    def grab(self) -> Frame:
        self.i = self.rec.i if self.clock_t0 is None else self.i + 1
        r = self.rec.row(self.i)
        f = int(r["frame"])
        color, depth = cap.read_color(self.rec.dir, f, self.rec.model), cap.read_depth(self.rec.dir, f, self.rec.model)
        if self.clock_t0 is None:
            return Frame(color, depth, float(r.get("t_color", 0.0)), float(r.get("t_depth", 0.0)))
        t = time.monotonic() - self.clock_t0
        return Frame(color, depth, t, t)


class ReplayRig(Rig):
    backend = "replay"
    reproducible = True  # the same recording gives the same frames

    def __init__(self, rec: Recording):
        super().__init__(ReplayRobot(rec), ReplayCamera(rec))
        self.rec = rec

    def prepare(self, frame_index: int) -> None:
        self.rec.i = frame_index

    def truth(self) -> dict | None:
        return self.rec.truth_of(self.rec.i)

    def truth_static(self) -> dict | None:
        return None if self.rec.truth is None else self.rec.truth["static"]

    def info(self) -> dict:
        return {"backend": self.backend, "replayed": str(self.rec.folder), "camera": self.camera.model.name}


# --- cameras -----------------------------------------------------------------------------------

class KinectV2Camera(Camera):
    """A Kinect V2 through libfreenect2 (``pip install -e '.[kinect]'``, with libfreenect2 built).

    camera.json takes the device's factory intrinsics (IR/depth and color); libfreenect2 does not
    expose the color-depth extrinsics as a rigid transform, so ``T_K_C`` is the preset's 52 mm
    baseline until a stereo calibration replaces it. libfreenect2's images are mirrored; they are
    flipped back here so that pixels follow the camera's optics.
    """

    def __init__(self, cc, clock_t0: float):
        fn2 = import_optional("pylibfreenect2", "kinect", "rig.camera.device=kinect_v2")
        self.fn2, self.clock_t0, self.timeout_ms = fn2, clock_t0, int(cc.timeout_s * 1000)
        self.freenect = fn2.Freenect2()
        if self.freenect.enumerateDevices() == 0:
            raise RigError("rig.camera.device=kinect_v2: no Kinect V2 found (USB 3 port? power?)")
        serial = cc.serial or self.freenect.getDeviceSerialNumber(0)
        try:
            pipeline = fn2.OpenGLPacketPipeline()
        except Exception:  # no GPU context: the CPU decoder
            pipeline = fn2.CpuPacketPipeline()
        self.device = self.freenect.openDevice(serial, pipeline=pipeline)
        self.listener = fn2.SyncMultiFrameListener(fn2.FrameType.Color | fn2.FrameType.Depth)
        self.device.setColorFrameListener(self.listener)
        self.device.setIrAndDepthFrameListener(self.listener)
        self.device.start()
        ir, col = self.device.getIrCameraParams(), self.device.getColorCameraParams()
        base = CAMERA_PRESETS["kinect_v2"]()
        depth = PinholeCamera(512, 424, ir.fx, ir.fy, 511 - ir.cx, ir.cy, (ir.k1, ir.k2, 0.0, 0.0, ir.k3))
        color = PinholeCamera(1920, 1080, col.fx, col.fy, 1919 - col.cx, col.cy)
        self.model = RGBDCamera(depth, color, base.T_K_C, name=f"kinect_v2:{serial}")

    def grab(self) -> Frame:
        frames = self.listener.waitForNewFrame(self.timeout_ms)
        if not frames:
            raise RigError(f"rig.camera: no Kinect frame within {self.timeout_ms} ms")
        t = time.monotonic() - self.clock_t0
        try:
            bgrx = np.asarray(frames["color"].asarray(), dtype=np.uint8)
            depth = np.asarray(frames["depth"].asarray(), dtype=np.float32)
            color = np.ascontiguousarray(bgrx[:, ::-1, 2::-1])  # mirror back, BGRX -> RGB
            d = np.ascontiguousarray(depth[:, ::-1])
            d = np.where(np.isfinite(d) & (d > 0), np.rint(d), 0).astype(np.uint16)
        finally:
            self.listener.release(frames)
        return Frame(color, d, t, t)

    def close(self) -> None:
        self.device.stop()
        self.device.close()


class RealSenseCamera(Camera):
    """An Intel RealSense (D4xx) through librealsense (``pip install -e '.[realsense]'``)."""

    def __init__(self, cc, clock_t0: float):
        rs = import_optional("pyrealsense2", "realsense", "rig.camera.device=realsense")
        self.rs, self.clock_t0, self.timeout_ms = rs, clock_t0, int(cc.timeout_s * 1000)
        self.pipe = rs.pipeline()
        conf = rs.config()
        if cc.serial:
            conf.enable_device(cc.serial)
        conf.enable_stream(rs.stream.depth, 848, 480, rs.format.z16, 30)
        conf.enable_stream(rs.stream.color, 1280, 720, rs.format.rgb8, 30)
        try:
            profile = self.pipe.start(conf)
        except RuntimeError as e:
            raise RigError(f"rig.camera.device=realsense: {e}") from None
        self.depth_scale_mm = profile.get_device().first_depth_sensor().get_depth_scale() * 1000.0
        dp = profile.get_stream(rs.stream.depth).as_video_stream_profile()
        cp = profile.get_stream(rs.stream.color).as_video_stream_profile()

        def pinhole(p):
            i = p.get_intrinsics()
            return PinholeCamera(i.width, i.height, i.fx, i.fy, i.ppx, i.ppy, tuple(list(i.coeffs)[:5]))

        ex = dp.get_extrinsics_to(cp)  # depth -> color: p_C = R p_K + t (m)
        T_C_K = geo.make_T(np.asarray(ex.rotation, float).reshape(3, 3).T, np.asarray(ex.translation) * 1000.0)
        self.model = RGBDCamera(pinhole(dp), pinhole(cp), geo.inv(T_C_K), name="realsense")

    def grab(self) -> Frame:
        try:
            fs = self.pipe.wait_for_frames(self.timeout_ms)
        except RuntimeError:
            raise RigError(f"rig.camera: no RealSense frame within {self.timeout_ms} ms") from None
        t = time.monotonic() - self.clock_t0
        depth = np.asanyarray(fs.get_depth_frame().get_data()).astype(np.float32) * self.depth_scale_mm
        color = np.ascontiguousarray(np.asanyarray(fs.get_color_frame().get_data()))
        return Frame(color, np.clip(np.rint(depth), 0, 65535).astype(np.uint16), t, t)

    def close(self) -> None:
        self.pipe.stop()


def make_camera(cfg, session: str, clock_t0: float) -> Camera:
    cc = cfg.rig.camera
    if cc.device == "kinect_v2":
        return KinectV2Camera(cc, clock_t0)
    if cc.device == "realsense":
        return RealSenseCamera(cc, clock_t0)
    if cc.device == "replay":
        return ReplayCamera(Recording(replay_session_dir(cc.replay_dir, session)), clock_t0)
    raise RigError(f"rig.camera.device: {cc.device!r} cannot be used with rig.backend={cfg.rig.backend}")


# --- the UR rig ----------------------------------------------------------------------------------

class URRig(Rig):
    backend = "ur"

    def __init__(self, robot: URRobot, camera: Camera):
        super().__init__(robot, camera)

    def info(self) -> dict:
        r: URRobot = self.robot
        return {"backend": self.backend, "camera": self.camera.model.name, "robot": r.where,
                "controller_version": ".".join(map(str, r.version)), "clock": r.clock()}


def make_ur_rig(cfg, session: str, receive_cls=None, control_cls=None, camera_factory=None) -> URRig:
    """Connect the robot first (a wrong host fails before a camera is opened), then the camera.
    ``camera_factory(cfg, session, clock_t0)`` defaults to ``make_camera`` (tests pass fakes)."""
    t0 = time.monotonic()
    robot = URRobot(cfg.rig.robot, t0, move=True, receive_cls=receive_cls, control_cls=control_cls)
    try:
        cam = (camera_factory or make_camera)(cfg, session, t0)
    except BaseException:
        robot.close()
        raise
    return URRig(robot, cam)


def make_replay_rig(cfg, session: str) -> ReplayRig:
    rec = Recording(replay_session_dir(cfg.rig.camera.replay_dir, session))
    log.info("replaying %s (%d frames)", rec.folder, len(rec.frames))
    return ReplayRig(rec)
