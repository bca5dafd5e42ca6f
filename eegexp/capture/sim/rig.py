"""The simulated rig: a UR3-like robot with kinematic errors and a Kinect V2-like camera.

The world is fixed by the config: the camera at ``T_R_K`` (a look-at pose), the head phantom
on the flange at ``T_EF_H`` (or the checkerboard at ``T_EF_CB`` for calibration). The robot
reports the pose it was sent to, but the flange really sits where an unmodelled kinematic
error (scale and tilt that grow across the workspace) plus repeatability noise puts it, so
hand-eye calibration is not trivially exact. All noise is seeded per frame.
"""

from __future__ import annotations

import hashlib
import zlib
from pathlib import Path

import numpy as np

from ...core import geometry as geo
from ...core.camera import CAMERA_PRESETS, PinholeCamera, RGBDCamera
from ...core.errors import ConfigError
from ..rig.base import Camera, Frame, Rig, Robot
from .phantom import PART_ELECTRODE0, checkerboard, head_phantom
from .render import RayCaster, WallPaint, color_sensor, depth_sensor, electrode_truth


def _unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.standard_normal(3)
    return v / np.linalg.norm(v)


def sim_T_R_K(scene_cfg) -> np.ndarray:
    """The true camera pose in the robot base (look-at from the config)."""
    return geo.look_at(scene_cfg.camera_eye_R, scene_cfg.camera_target_R, scene_cfg.camera_up_R)


# which part of the rig a domain's key replaces (conf: rig.sim.domains)
DOMAIN_SCENE_KEYS = ("skin_color", "cap_color", "electrode_color", "wall_color", "wall_texture")
DOMAIN_SENSOR_KEYS = ("ambient", "diffuse", "light_temperature_k", "depth_noise_base_mm", "depth_noise_mm_at_1m")


def session_look(sim, preset: str, phantom: str | None, domains=()):
    """What the camera of a session films: the scene (the rig's, with the head and colours of ``phantom``,
    ``rig.sim.phantoms``), the sensor's settings (``rig.sim.camera``) and the camera preset, each with the
    keys the session's ``domains`` (``rig.sim.domains``, applied in order) set."""
    scene, sensor = {}, {}
    if phantom is not None:
        if phantom not in sim.phantoms:
            raise ConfigError(f"rig.sim.phantoms: no phantom {phantom!r} (known: {sorted(sim.phantoms)})")
        p = sim.phantoms[phantom]
        scene = {"head": p.head, **{k: p[k] for k in ("skin_color", "cap_color", "electrode_color")
                                   if p.get(k) is not None}}
    known = sim.get("domains") or {}
    for name in domains:
        if name not in known:
            raise ConfigError(f"rig.sim.domains: no domain {name!r} (known: {sorted(known)})")
        d = known[name]
        scene.update({k: d[k] for k in DOMAIN_SCENE_KEYS if d.get(k) is not None})
        sensor.update({k: d[k] for k in DOMAIN_SENSOR_KEYS if d.get(k) is not None})
        preset = d.camera_preset or preset
    return _Overlay(sim.scene, scene), _Overlay(sim.camera, sensor), preset


class _Overlay:
    """A config section with some keys replaced (a phantom's head and colours, a domain's light)."""

    def __init__(self, base, over: dict):
        self._base, self._over = base, over

    def __getattr__(self, key):
        return self._over[key] if key in self._over else getattr(self._base, key)

    def get(self, key, default=None):
        return self._over[key] if key in self._over else self._base.get(key, default)


class SimWorld:
    """State shared by the simulated robot and camera: the true flange pose and the frame's RNG."""

    def __init__(self, cfg, session: str):
        sim = cfg.rig.sim
        self.cfg = cfg
        self.session = session
        self.seed = int(cfg.seed)
        self.session_code = zlib.crc32(session.encode())
        sess = cfg.capture.sessions[session]
        self.target = sess.target
        self.phantom = sess.get("phantom")
        self.domains = list(sess.get("domains") or [])
        self.scene, self.sensor, preset = session_look(sim, cfg.rig.camera.preset, self.phantom, self.domains)
        if self.target == "head":
            self.mesh = head_phantom(cfg.eeg_cap, self.scene)
            self.T_EF_O = geo.pose_to_T(sim.scene.T_EF_H)
        elif self.target == "checkerboard":
            cb = cfg.calibration.checkerboard
            self.mesh = checkerboard(tuple(cb.inner_corners), cb.square_mm)
            self.T_EF_O = geo.pose_to_T(sim.scene.T_EF_CB)
        else:
            raise ConfigError(f"capture.sessions.{session}.target: unknown target {self.target!r}")
        if preset not in CAMERA_PRESETS:
            raise ConfigError(f"rig.camera.preset: unknown camera {preset!r} (known: {sorted(CAMERA_PRESETS)})")
        self.factory_camera: RGBDCamera = CAMERA_PRESETS[preset]()
        # the physical rig is the same in every session: its hidden errors depend on the seed alone
        rig_rng = np.random.default_rng([self.seed, 1])
        cam = sim.camera
        dT = geo.make_T(
            geo.rotvec_to_matrix(np.radians(cam.extrinsic_error_deg) * _unit(rig_rng)),
            cam.extrinsic_error_mm * _unit(rig_rng),
        )
        self.T_K_C_true = self.factory_camera.T_K_C @ dT
        # the true depth intrinsics differ from the factory ones by a small focal and centre error
        f = self.factory_camera.depth
        dc = cam.principal_point_error_px * _unit(rig_rng)[:2]
        self.true_camera = RGBDCamera(
            depth=PinholeCamera(f.width, f.height, f.fx * (1 + cam.focal_error), f.fy * (1 + cam.focal_error),
                                f.cx + dc[0], f.cy + dc[1], f.dist),
            color=self.factory_camera.color, T_K_C=self.T_K_C_true, name=self.factory_camera.name,
        )
        self.T_R_K = sim_T_R_K(sim.scene)
        self.caster = RayCaster(self.mesh, sim.scene.wall_distance_mm,
                                WallPaint(np.asarray(self.scene.wall_color) / 255.0, self.scene.get("wall_texture")))
        self.center_R = np.asarray(cfg.rig.limits.workspace.center, dtype=float)
        self.R_nominal = geo.rotvec_to_matrix(np.asarray(cfg.rig.limits.orientation.nominal_rotvec, dtype=float))
        self.rng = np.random.default_rng([self.seed, self.session_code, 0])
        self.frame_index = 0
        self.T_R_EF_reported: np.ndarray | None = None
        self.T_R_EF_actual: np.ndarray | None = None

    def prepare(self, frame_index: int) -> None:
        self.frame_index = int(frame_index)
        self.rng = np.random.default_rng([self.seed, self.session_code, self.frame_index + 1])

    @property
    def clock(self) -> float:
        return self.frame_index * float(self.cfg.rig.sim.frame_period_s)

    def actual_pose(self, T_R_EF_reported: np.ndarray) -> np.ndarray:
        """Where the flange really is when the robot reports ``T_R_EF_reported``."""
        r = self.cfg.rig.sim.robot
        p = T_R_EF_reported[:3, 3]
        d = (p - self.center_R) / 1000.0
        p_act = p * (1.0 + np.asarray(r.scale_error, dtype=float))
        tilt = np.radians(r.tilt_error_deg_per_m) * np.array([d[1], -d[0], 0.0])
        # the wrist turns a little more than commanded: deviations from nominal scale up
        dev = geo.matrix_to_rotvec(self.R_nominal.T @ T_R_EF_reported[:3, :3])
        R_rep = self.R_nominal @ geo.rotvec_to_matrix((1.0 + r.rotation_scale_error) * dev)
        R_act = geo.rotvec_to_matrix(tilt) @ R_rep
        noise_R = geo.rotvec_to_matrix(np.radians(r.repeatability_deg) * self.rng.standard_normal(3))
        p_act = p_act + r.repeatability_mm * self.rng.standard_normal(3)
        return geo.make_T(noise_R @ R_act, p_act)

    def T_K_O(self) -> np.ndarray:
        return geo.inv(self.T_R_K) @ self.T_R_EF_actual @ self.T_EF_O


class SimRobot(Robot):
    def __init__(self, world: SimWorld):
        self.world = world

    def move_to(self, T_R_EF: np.ndarray) -> None:
        w = self.world
        settle = w.cfg.rig.sim.robot.settle_error_mm * w.rng.standard_normal(3)
        reported = np.array(T_R_EF, dtype=float)
        reported[:3, 3] += settle
        w.T_R_EF_reported = reported
        w.T_R_EF_actual = w.actual_pose(reported)

    def current_pose(self) -> None:
        return None  # the simulated flange appears at the first pose

    def get_pose(self) -> tuple[np.ndarray, float]:
        if self.world.T_R_EF_reported is None:
            raise RuntimeError("simulated robot: get_pose before the first move")
        return self.world.T_R_EF_reported.copy(), self.world.clock


class SimCamera(Camera):
    def __init__(self, world: SimWorld):
        self.world = world
        self.model = world.factory_camera

    def grab(self) -> Frame:
        w = self.world
        if w.T_R_EF_actual is None:
            raise RuntimeError("simulated camera: grab before the first move")
        cfg = w.sensor
        T_O_K = geo.inv(w.T_K_O())
        true = w.true_camera  # what the sensor really is; camera.json carries the factory model
        hits_d = w.caster.cast(true.depth, T_O_K, np.eye(4))
        depth = depth_sensor(hits_d, true.depth, cfg, w.rng)
        hits_c = w.caster.cast(true.color, T_O_K @ true.T_K_C, true.T_K_C)
        color = color_sensor(hits_c, true.color, cfg, w.rng)
        # the two streams are not synchronized: a few ms apart, after the pose sample
        t_depth = w.clock + 0.010 + 0.004 * w.rng.random()
        t_color = t_depth + 0.003 + 0.004 * w.rng.random()
        return Frame(color=color, depth=depth, t_color=float(t_color), t_depth=float(t_depth))


class SimRig(Rig):
    backend = "sim"
    reproducible = True

    def __init__(self, world: SimWorld):
        super().__init__(SimRobot(world), SimCamera(world))
        self.world = world

    def prepare(self, frame_index: int) -> None:
        self.world.prepare(frame_index)

    def truth(self) -> dict:
        w = self.world
        out = {"T_R_EF": w.T_R_EF_actual.copy(), "T_K_O": w.T_K_O()}
        if w.target == "head":
            m = w.mesh.meta
            n = len(m["electrode_names"])
            out.update(
                electrode_truth(
                    w.caster, w.true_camera.depth, out["T_K_O"], m["electrodes_H"], m["electrode_normals_H"],
                    PART_ELECTRODE0 + np.arange(n),
                )
            )
        return out

    def truth_static(self) -> dict:
        w = self.world
        d = {
            "target": w.target,
            "T_R_K": w.T_R_K.tolist(),
            "T_K_C": w.T_K_C_true.tolist(),
            "depth_camera": w.true_camera.depth.to_dict(),
            "units": "mm",
        }
        if w.target == "head":
            d["T_EF_H"] = w.T_EF_O.tolist()
            d["electrode_names"] = list(w.mesh.meta["electrode_names"])
            d["electrodes_H"] = np.asarray(w.mesh.meta["electrodes_H"]).tolist()
            d["fiducial_names"] = list(w.mesh.meta["fiducial_names"])
            d["fiducials_H"] = np.asarray(w.mesh.meta["fiducials_H"]).tolist()
            head = w.scene.get("head")
            d["phantom"] = w.phantom
            if w.domains:
                d["domains"] = w.domains
            d["head"] = {"scale": w.mesh.meta["head_scale"], "extents_mm": w.mesh.meta["head_extents_mm"],
                         "deformation_mm": 0.0 if head is None else float(head.deformation_mm),
                         "deformation_seed": 0 if head is None else int(head.deformation_seed)}
        else:
            d["T_EF_CB"] = w.T_EF_O.tolist()
            d["corners_CB"] = np.asarray(w.mesh.meta["corners_CB"]).tolist()
        return d

    def code_fingerprint(self) -> str:
        pkg = Path(__file__).resolve().parents[2]  # eegexp/: the simulator and the core it renders with
        h = hashlib.sha256()
        for p in sorted([*pkg.joinpath("capture", "sim").glob("*.py"), pkg / "core" / "camera.py", pkg / "core" / "geometry.py"]):
            h.update(p.read_bytes())
        return h.hexdigest()[:16]

    def info(self) -> dict:
        return {"backend": self.backend, "camera": self.camera.model.name, "target": self.world.target}


def make_sim_rig(cfg, session: str) -> SimRig:
    return SimRig(SimWorld(cfg, session))
