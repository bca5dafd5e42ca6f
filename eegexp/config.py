"""Structured configs: the schema of ``conf/``, registered with Hydra's ConfigStore.

OmegaConf checks types when Hydra composes the tree; :func:`validate` then checks ranges
and choices declared in each field's metadata (``gt``, ``ge``, ``le``, ``lt``, ``len``,
``choices``) and a few cross-key rules, raising :class:`ConfigError` naming the full key.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig, ListConfig, OmegaConf

from .errors import ConfigError

CONF_DIR = Path(__file__).resolve().parent.parent / "conf"

SESSIONS = ("calib", "train", "test")
TARGETS = ("head", "checkerboard")
BACKENDS = ("sim", "ur", "replay")
CAMERA_DEVICES = ("sim", "kinect_v2", "realsense", "replay")
SKIP_KEYS = {"out_dir"}  # resolved per stage call (it names the stage); composing without it is fine


def _f(default: Any = MISSING, **checks: Any):
    """A dataclass field with range metadata. Values live in conf/*.yaml (one source of truth);
    the schema holds types and ranges, so most fields default to MISSING."""
    if isinstance(default, list):
        return field(default_factory=lambda d=default: list(d), metadata=checks)
    return field(default=default, metadata=checks)


@dataclass
class PathsConf:
    results: str = MISSING
    root: str = MISSING


@dataclass
class BoxConf:
    center: list[float] = _f(MISSING, len=3)
    size: list[float] = _f(MISSING, len=3, gt=0)


@dataclass
class OrientationConf:
    nominal_rotvec: list[float] = _f(MISSING, len=3)
    limits_deg: list[float] = _f(MISSING, len=3, ge=0, le=90)


@dataclass
class LimitsConf:
    """The rig's safety envelope: every planned pose must lie inside it."""

    workspace: BoxConf = field(default_factory=BoxConf)
    orientation: OrientationConf = field(default_factory=OrientationConf)
    max_step_mm: Optional[float] = _f(None, gt=0)


@dataclass
class CameraConf:
    preset: str = _f(MISSING, choices=("kinect_v2",))
    filter_occlusions: bool = MISSING
    device: str = _f("sim", choices=CAMERA_DEVICES)   # what grabs the frames
    serial: Optional[str] = None                      # a camera's serial number (null: the first found)
    replay_dir: Optional[str] = None                  # device=replay: a capture session folder to replay
    timeout_s: float = _f(5.0, gt=0)                  # waiting for a frame from a device


@dataclass
class URConf:
    """A UR robot over ur-rtde (rig.backend=ur). SI units are converted in eegexp/rig/ur.py only."""

    host: str = MISSING
    connect_timeout_s: float = _f(MISSING, gt=0)
    frequency_hz: float = _f(MISSING)                 # RTDE rate; -1: the controller's (125 Hz CB3, 500 Hz e-Series)
    speed_mm_s: float = _f(MISSING, gt=0)
    acceleration_mm_s2: float = _f(MISSING, gt=0)
    max_speed_mm_s: float = _f(MISSING, gt=0)          # caps: a configured speed above them is refused
    max_acceleration_mm_s2: float = _f(MISSING, gt=0)
    settle_s: float = _f(MISSING, ge=0)               # stop-and-go: wait after a move before the frame
    settle_tolerance_mm: float = _f(MISSING, gt=0)    # ... until the reported pose is this close to the target
    settle_timeout_s: float = _f(MISSING, gt=0)
    reconnect_attempts: int = _f(MISSING, ge=0)       # a lost RTDE connection while logging poses


@dataclass
class SimRobotConf:
    repeatability_mm: float = _f(MISSING, ge=0)
    repeatability_deg: float = _f(MISSING, ge=0)
    settle_error_mm: float = _f(MISSING, ge=0)
    scale_error: list[float] = _f(MISSING, len=3, gt=-0.1, lt=0.1)
    tilt_error_deg_per_m: float = _f(MISSING, ge=0)
    rotation_scale_error: float = _f(MISSING, gt=-0.2, lt=0.2)


@dataclass
class SimCameraConf:
    depth_noise_base_mm: float = _f(MISSING, ge=0)
    depth_noise_mm_at_1m: float = _f(MISSING, ge=0)
    depth_bias_mm: float = MISSING
    grazing_cos: float = _f(MISSING, gt=0, lt=1)
    dropout_fraction: float = _f(MISSING, ge=0, le=1)
    edge_threshold_mm: float = _f(MISSING, gt=0)
    flying_pixel_fraction: float = _f(MISSING, ge=0, le=1)
    min_range_mm: float = _f(MISSING, ge=0)
    max_range_mm: float = _f(MISSING, gt=0)
    ambient: float = _f(MISSING, ge=0)
    diffuse: float = _f(MISSING, ge=0)
    color_noise: float = _f(MISSING, ge=0)
    color_blur_px: float = _f(MISSING, ge=0)
    extrinsic_error_mm: float = _f(MISSING, ge=0)
    extrinsic_error_deg: float = _f(MISSING, ge=0)
    focal_error: float = _f(MISSING, gt=-0.1, lt=0.1)
    principal_point_error_px: float = _f(MISSING, ge=0)


@dataclass
class SimSceneConf:
    camera_eye_R: list[float] = _f(MISSING, len=3)
    camera_target_R: list[float] = _f(MISSING, len=3)
    camera_up_R: list[float] = _f(MISSING, len=3)
    wall_distance_mm: float = _f(MISSING, gt=0)
    T_EF_H: list[float] = _f(MISSING, len=6)
    T_EF_CB: list[float] = _f(MISSING, len=6)
    head_subdivisions: int = _f(MISSING, ge=0, le=3)
    skin_color: list[int] = _f(MISSING, len=3, ge=0, le=255)
    cap_color: list[int] = _f(MISSING, len=3, ge=0, le=255)
    electrode_color: list[int] = _f(MISSING, len=3, ge=0, le=255)
    wall_color: list[int] = _f(MISSING, len=3, ge=0, le=255)


@dataclass
class SimConf:
    frame_period_s: float = _f(MISSING, gt=0)
    robot: SimRobotConf = field(default_factory=SimRobotConf)
    camera: SimCameraConf = field(default_factory=SimCameraConf)
    scene: SimSceneConf = field(default_factory=SimSceneConf)


@dataclass
class RigConf:
    backend: str = _f(MISSING, choices=BACKENDS)
    camera: CameraConf = field(default_factory=CameraConf)
    limits: LimitsConf = field(default_factory=LimitsConf)
    sim: Optional[SimConf] = None
    robot: Optional[URConf] = None


@dataclass
class CapConf:
    name: str = MISSING
    montage: str = MISSING
    electrodes: list[str] = _f(MISSING, minlen=1)
    electrode_radius_mm: float = _f(MISSING, gt=0)
    electrode_height_mm: float = _f(MISSING, gt=0)
    cap_margin_mm: float = _f(MISSING, ge=0)


@dataclass
class SessionConf:
    n_frames: int = _f(MISSING, ge=1)
    target: str = _f(MISSING, choices=TARGETS)
    orientation_limits_deg: list[float] = _f(MISSING, len=3, ge=0, le=90)
    start_at_home: bool = False


@dataclass
class ContinuousConf:
    max_pose_gap_s: float = _f(MISSING, gt=0)   # a frame farther than this from any pose sample is dropped
    frame_period_s: float = _f(MISSING, ge=0)   # grab a frame at most this often while the robot moves


@dataclass
class CaptureConf:
    workspace: BoxConf = field(default_factory=BoxConf)
    sessions: dict[str, SessionConf] = field(default_factory=dict)
    mode: str = _f(MISSING, choices=("stop_and_go", "continuous"))
    continuous: ContinuousConf = field(default_factory=ContinuousConf)
    dry_run: bool = False                       # print the checked plan and move nothing
    order: str = _f("sampled", choices=("sampled", "short_path"))
    png_compression: int = _f(MISSING, ge=0, le=9)
    plan_file: Optional[str] = None


@dataclass
class CheckerboardConf:
    inner_corners: list[int] = _f(MISSING, len=2, ge=2)
    square_mm: float = _f(MISSING, gt=0)


@dataclass
class CalibrationConf:
    capture_dir: str = MISSING
    checkerboard: CheckerboardConf = field(default_factory=CheckerboardConf)
    n_solve: int = _f(MISSING, ge=3)
    n_eval: int = _f(MISSING, ge=1)
    max_reprojection_px: float = _f(MISSING, gt=0)
    methods: list[str] = _f(MISSING, minlen=1, choices=("qr24", "qr24_refine", "shah", "li"))
    select: str = _f(MISSING, choices=("best", "qr24", "qr24_refine", "shah", "li"))


@dataclass
class LabelsConf:
    reference_capture_dir: str = MISSING
    reference_frame: Optional[int] = _f(None, ge=0)
    reference: str = MISSING
    handeye: str = MISSING
    capture_dir: str = MISSING
    manual_capture_dir: str = MISSING
    manual: str = MISSING
    depth_search_px: int = _f(MISSING, ge=0, le=20)
    visible_max_distance_mm: float = _f(MISSING, gt=0)
    search_radius_px: int = _f(MISSING, ge=1)
    annotation_noise_px: float = _f(MISSING, ge=0)
    manual_noise_px: float = _f(MISSING, ge=0)
    manual_min_cos: float = _f(MISSING, ge=0, le=1)


@dataclass
class ModelConf:
    arch: str = MISSING
    name: str = MISSING
    short: str = MISSING
    pretrained_file: Optional[str] = None


@dataclass
class ModalityConf:
    name: str = _f(MISSING, choices=("rgb", "d", "rgbd"))
    channels: int = _f(MISSING, ge=1, le=4)


@dataclass
class TargetConf:
    name: str = _f(MISSING, choices=("2d", "3d"))
    dims: int = _f(MISSING, ge=2, le=3)


@dataclass
class TrainConf:
    epochs: int = _f(MISSING, ge=1)
    batch_size: int = _f(MISSING, ge=1)
    lr: float = _f(MISSING, gt=0)
    lr_step_epochs: int = _f(MISSING, ge=1)
    lr_gamma: float = _f(MISSING, gt=0, le=1)
    loss: str = _f(MISSING, choices=("mse",))
    val_fraction: float = _f(MISSING, gt=0, lt=1)
    device: str = MISSING
    amp: bool = MISSING
    channels_last: bool = MISSING
    max_steps_per_epoch: Optional[int] = _f(None, ge=1)
    dataset_dir: str = MISSING
    seed: int = _f(MISSING, ge=0)


@dataclass
class GridConf:
    archs: list[str] = _f(MISSING, minlen=1)
    modalities: list[str] = _f(MISSING, minlen=1, choices=("rgb", "d", "rgbd"))
    targets: list[str] = _f(MISSING, minlen=1, choices=("2d", "3d"))


@dataclass
class DatasetConf:
    capture_dir: str = MISSING
    labels: str = MISSING
    train_labels: str = MISSING
    margin_px: int = _f(MISSING, ge=0)
    scale: float = _f(MISSING, gt=0, le=4)


@dataclass
class EvaluateConf:
    model: Optional[str] = None
    dataset_dir: str = MISSING
    manual: str = MISSING
    latency_runs: int = _f(MISSING, ge=1)


@dataclass
class ReportConf:
    runs_dir: str = MISSING
    calibration: str = MISSING
    label_quality: str = MISSING
    allow_missing: bool = False


@dataclass
class AnnotateUIConf:
    capture_dir: Optional[str] = None
    mode: str = _f("auto", choices=("auto", "manual", "reference"))
    port: int = _f(0, ge=0, le=65535)
    open_browser: bool = False
    hints: Optional[str] = None


@dataclass
class PredictConf:
    model: Optional[str] = None
    input: Optional[str] = None
    depth: Optional[str] = None
    camera: Optional[str] = None
    frames: Optional[list[int]] = None
    n_frames: int = _f(1, ge=1)
    out: Optional[str] = None
    onnx: Optional[str] = None


@dataclass
class ExportConf:
    source: Optional[str] = None
    frame: Optional[int] = _f(None, ge=0)
    frame_of_reference: str = _f("K", choices=("K", "head"))
    formats: list[str] = _f(["bids", "elc", "fif"], minlen=1)
    reference: str = MISSING
    reference_capture_dir: str = MISSING
    handeye: str = MISSING
    capture_dir: Optional[str] = None


@dataclass
class Config:
    experiment_name: str = MISSING
    seed: int = _f(MISSING, ge=0)
    session: str = _f(MISSING, choices=SESSIONS)
    out_dir: str = MISSING
    run_name: str = MISSING
    weights_dir: Optional[str] = None
    replay_dir: Optional[str] = None
    grid: GridConf = field(default_factory=GridConf)
    dataset: DatasetConf = field(default_factory=DatasetConf)
    evaluate: EvaluateConf = field(default_factory=EvaluateConf)
    report: ReportConf = field(default_factory=ReportConf)
    annotate_ui: AnnotateUIConf = field(default_factory=AnnotateUIConf)
    predict: PredictConf = field(default_factory=PredictConf)
    export: ExportConf = field(default_factory=ExportConf)
    paths: PathsConf = field(default_factory=PathsConf)
    rig: RigConf = field(default_factory=RigConf)
    cap: CapConf = field(default_factory=CapConf)
    capture: CaptureConf = field(default_factory=CaptureConf)
    calibration: CalibrationConf = field(default_factory=CalibrationConf)
    labels: LabelsConf = field(default_factory=LabelsConf)
    model: ModelConf = field(default_factory=ModelConf)
    modality: ModalityConf = field(default_factory=ModalityConf)
    target: TargetConf = field(default_factory=TargetConf)
    train: TrainConf = field(default_factory=TrainConf)


def default_out_dir(job: str, *, _root_: DictConfig) -> str:
    """Where a stage writes when no ``out_dir`` is given (DESIGN.md's layout), by the stage's name."""
    root, session = _root_.paths.root, _root_.session
    table = {
        "capture": f"{root}/capture/{session}", "calibrate": f"{root}/calibration",
        "annotate": f"{root}/annotations", "manual": f"{root}/annotations",
        "labels": f"{root}/labels", "label_quality": f"{root}/labels",
        "dataset": f"{root}/dataset/{session}", "train": f"{root}/runs/{_root_.run_name}",
        "evaluate": f"{root}/runs/{_root_.run_name}", "report": f"{root}/report",
        "annotate_ui": f"{root}/annotations", "predict": f"{root}/predict",
        "export": f"{root}/export",
    }
    if job not in table:
        raise ConfigError(f"out_dir: no default for {job!r}; pass out_dir=...")
    return table[job]


def register() -> None:
    """Register the schema as ``eegexp_schema`` (the first entry of conf/config.yaml's defaults)
    and the ``eegexp_out_dir`` resolver."""
    ConfigStore.instance().store(name="eegexp_schema", node=Config)
    if not OmegaConf.has_resolver("eegexp_out_dir"):
        OmegaConf.register_new_resolver("eegexp_out_dir", default_out_dir)


register()


def _check_value(key: str, value: Any, meta: dict) -> None:
    if value is None:
        return
    if isinstance(value, (list, ListConfig)):
        if "len" in meta and len(value) != meta["len"]:
            raise ConfigError(f"{key}: expected {meta['len']} values, got {len(value)} ({list(value)})")
        if "minlen" in meta and len(value) < meta["minlen"]:
            raise ConfigError(f"{key}: needs at least {meta['minlen']} entries")
        for i, v in enumerate(value):
            _check_value(f"{key}[{i}]", v, {k: m for k, m in meta.items() if k not in ("len", "minlen")})
        return
    if "choices" in meta and value not in meta["choices"]:
        raise ConfigError(f"{key}: {value!r} is not one of {list(meta['choices'])}")
    bounds = {"gt": (lambda v, b: v > b, ">"), "ge": (lambda v, b: v >= b, ">="),
              "lt": (lambda v, b: v < b, "<"), "le": (lambda v, b: v <= b, "<=")}
    for name, (ok, sym) in bounds.items():
        if name in meta and not ok(value, meta[name]):
            raise ConfigError(f"{key}: {value!r} must be {sym} {meta[name]}")


def _walk(schema: type, node: DictConfig, prefix: str) -> None:
    for f in dataclasses.fields(schema):
        key = f"{prefix}{f.name}"
        if key in SKIP_KEYS:
            continue
        if OmegaConf.is_missing(node, f.name):
            raise ConfigError(f"{key}: no value given")
        value = node[f.name]
        inner = _optional_dataclass(f.type)
        if inner is not None:
            if value is not None:
                _walk(inner, value, key + ".")
            continue
        if f.name == "sessions" and schema is CaptureConf:
            for name, sess in value.items():
                _walk(SessionConf, sess, f"{key}.{name}.")
            continue
        _check_value(key, value, dict(f.metadata))


def _optional_dataclass(tp) -> type | None:
    """The dataclass of a field typed ``X`` or ``Optional[X]`` with X a dataclass, else None."""
    import typing

    if dataclasses.is_dataclass(tp):
        return tp
    args = [a for a in typing.get_args(tp) if a is not type(None)]
    return args[0] if len(args) == 1 and dataclasses.is_dataclass(args[0]) else None


def _resolve_types(schema: type) -> None:
    # dataclass field types are strings under `from __future__ import annotations`
    import typing

    hints = typing.get_type_hints(schema)
    for f in dataclasses.fields(schema):
        f.type = hints[f.name]
        inner = _optional_dataclass(f.type)
        if inner is not None:
            _resolve_types(inner)


_resolve_types(Config)


def validate(cfg: DictConfig) -> DictConfig:
    """Check ranges, choices and cross-key rules; raise ConfigError naming the first bad key."""
    _walk(Config, cfg, "")
    sessions = cfg.capture.sessions
    for s in SESSIONS:
        if s not in sessions:
            raise ConfigError(f"capture.sessions: session {s!r} is missing")
    extra = set(sessions) - set(SESSIONS)
    if extra:
        raise ConfigError(f"capture.sessions: unknown session(s) {sorted(extra)} (known: {list(SESSIONS)})")
    if sessions.calib.target != "checkerboard":
        raise ConfigError("capture.sessions.calib.target: the calibration session must capture the checkerboard")
    for s in ("train", "test"):
        if sessions[s].target != "head":
            raise ConfigError(f"capture.sessions.{s}.target: must be 'head'")
    cal = cfg.calibration
    if cal.n_solve + cal.n_eval > sessions.calib.n_frames:
        raise ConfigError(
            f"calibration.n_solve + calibration.n_eval = {cal.n_solve + cal.n_eval} exceeds "
            f"capture.sessions.calib.n_frames = {sessions.calib.n_frames}"
        )
    cols, rows = cal.checkerboard.inner_corners
    if (cols + rows) % 2 == 0:
        raise ConfigError(
            f"calibration.checkerboard.inner_corners: {cols}x{rows} is symmetric under a half turn, so the "
            "corner order is ambiguous; use one odd and one even count (e.g. 8x5)"
        )
    _validate_rig(cfg)
    if cfg.modality.channels != {"rgb": 3, "d": 1, "rgbd": 4}[cfg.modality.name]:
        raise ConfigError(f"modality.channels: {cfg.modality.channels} does not fit modality {cfg.modality.name!r}")
    if cfg.target.dims != {"2d": 2, "3d": 3}[cfg.target.name]:
        raise ConfigError(f"target.dims: {cfg.target.dims} does not fit target {cfg.target.name!r}")
    return cfg


def _validate_rig(cfg: DictConfig) -> None:
    rig = cfg.rig
    if rig.backend == "sim":
        if rig.sim is None:
            raise ConfigError("rig.sim: no value given (the simulator's settings; rig=sim has them)")
        cam = rig.sim.camera
        if cam.min_range_mm >= cam.max_range_mm:
            raise ConfigError(f"rig.sim.camera.min_range_mm: {cam.min_range_mm} must be < max_range_mm {cam.max_range_mm}")
    if rig.backend == "ur":
        if rig.robot is None:
            raise ConfigError("rig.robot: no value given (the UR robot's host and motion caps; rig=ur_kinect has them)")
        r = rig.robot
        if r.speed_mm_s > r.max_speed_mm_s:
            raise ConfigError(f"rig.robot.speed_mm_s: {r.speed_mm_s:g} is above the cap rig.robot.max_speed_mm_s = "
                              f"{r.max_speed_mm_s:g}")
        if r.acceleration_mm_s2 > r.max_acceleration_mm_s2:
            raise ConfigError(f"rig.robot.acceleration_mm_s2: {r.acceleration_mm_s2:g} is above the cap "
                              f"rig.robot.max_acceleration_mm_s2 = {r.max_acceleration_mm_s2:g}")
        if rig.camera.device == "sim":
            raise ConfigError("rig.camera.device: a real robot needs a real camera (kinect_v2, realsense) or replay")
    if rig.backend == "replay" or rig.camera.device == "replay":
        if not rig.camera.replay_dir:
            raise ConfigError("replay_dir: the folder of the recorded sessions to replay is not set (replay_dir=/path, "
                              "in snakemake --config replay_dir=/path)")
    if cfg.capture.mode == "continuous" and rig.backend != "ur":
        raise ConfigError(f"capture.mode: continuous needs a robot that moves while the camera streams (rig.backend=ur), "
                          f"not {rig.backend!r}; use stop_and_go")


def compose(overrides: list[str] | None = None, config_dir: str | Path | None = None) -> DictConfig:
    """Compose the config tree like a stage app would (for Snakemake and tests); validated."""
    from hydra import compose as h_compose
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(Path(config_dir or CONF_DIR).resolve()), version_base="1.3"):
        cfg = h_compose(config_name="config", overrides=list(overrides or []))
    return validate(cfg)


def _override_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if v is None:
        return "null"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, (list, tuple)):
        return "[" + ",".join(_override_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ",".join(f"{k}:{_override_value(x)}" for k, x in v.items()) + "}"
    s = str(v)
    # Hydra's grammar treats these characters specially; quote such strings
    if any(c in s for c in " ,=[]{}()'\"\\:%@$") or s == "":
        return "'" + s.replace("\\", "\\\\").replace("'", "\\'") + "'"
    return s


def overrides_from_mapping(mapping: dict, prefix: str = "") -> list[str]:
    """Hydra override strings from a nested mapping (Snakemake's ``--config``).

    ``{"experiment": "paper", "paths": {"results": "/data"}}`` gives
    ``["experiment=paper", "paths.results=/data"]``: nested dicts become dotted keys, so
    ``snakemake --config experiment=paper paths='{results: /data}'`` reaches every stage.
    """
    out: list[str] = []
    for k, v in mapping.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and v and key.split(".")[0] != "hydra":
            out.extend(overrides_from_mapping(v, key + "."))
        else:
            out.append(f"{key}={_override_value(v)}")
    return out
