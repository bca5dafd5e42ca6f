"""The schema of ``conf/``: one dataclass per section, registered with Hydra's ConfigStore as
``eegexp_schema`` (the first entry of conf/config.yaml's defaults).

OmegaConf checks the types when Hydra composes the tree; the ranges and choices in each field's
metadata (``gt``, ``ge``, ``le``, ``lt``, ``len``, ``minlen``, ``choices``) are checked by
:mod:`eegexp.config.validation`. A value is written once: the sections
declared with their algorithms (capture, calibration, labels.refine/fused/views, model, train,
localize.method) hold their defaults there and conf/ only chooses; the other fields are MISSING here,
their values and comments in conf/*.yaml (``tests/unit/test_config.py`` refuses a default in both).
"""

from __future__ import annotations

import dataclasses
import typing
from dataclasses import dataclass, field
from typing import Any, Optional

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING

from ..calibration.settings import CalibrationSettings
from ..capture.settings import CaptureSettings
from ..core.camera import CAMERA_PRESETS
from ..core.settings import setting
from ..labels.settings import FuseSettings, RefineSettings, ViewSettings
from ..learn.settings import ADAPT_MODES, RUNTIMES, AdaptSettings, ModelSettings, TrainSettings
from ..localize.settings import LocalizeSettings

BACKENDS = ("sim", "ur", "replay")
CAMERA_DEVICES = ("sim", "kinect_v2", "realsense", "replay")


def _f(default: Any = MISSING, **checks: Any):
    """A dataclass field with range metadata (MISSING: its value is in conf/)."""
    return setting(default, **checks)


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
    preset: str = _f(MISSING, choices=tuple(CAMERA_PRESETS))
    filter_occlusions: bool = MISSING
    device: str = _f("sim", choices=CAMERA_DEVICES)   # what grabs the frames
    serial: Optional[str] = None                      # a camera's serial number (null: the first found)
    replay_dir: Optional[str] = None                  # device=replay: a capture session folder to replay
    timeout_s: float = _f(5.0, gt=0)                  # waiting for a frame from a device


@dataclass
class URConf:
    """A UR robot over ur-rtde (rig.backend=ur). SI units are converted in eegexp/capture/rig/ur.py only."""

    host: str = MISSING
    connect_timeout_s: float = _f(MISSING, gt=0)
    frequency_hz: float = _f(MISSING)                 # RTDE rate; -1: the controller's (125 Hz CB3, 500 Hz e-Series)
    speed_mm_s: float = _f(MISSING, gt=0)
    acceleration_mm_s2: float = _f(MISSING, gt=0)
    max_speed_mm_s: float = _f(MISSING, gt=0)          # caps: a configured speed above them is refused
    max_acceleration_mm_s2: float = _f(MISSING, gt=0)
    settle_s: float = _f(MISSING, ge=0)               # stop-and-go: the flange must stay this long ...
    settle_tolerance_mm: float = _f(MISSING, gt=0)    # ... this close to the target before the frame
    settle_timeout_s: float = _f(MISSING, gt=0)
    reconnect_attempts: int = _f(MISSING, ge=0)       # a lost RTDE connection is reconnected this often per session
    stall_timeout_s: float = _f(MISSING, gt=0)        # no new pose from the controller for this long: stop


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
    # the light's colour as a black body's temperature (a tungsten bulb 2700 K, daylight 6500 K);
    # null: white light. The camera does not white-balance it away.
    light_temperature_k: Optional[float] = _f(None, ge=1667, le=25000)


@dataclass
class HeadConf:
    """The phantom's size and shape: fsaverage's scalp scaled about the head's centre to a
    cranial breadth and length (null: fsaverage's own, 169 x 210 mm), and smoothly deformed."""

    length_mm: Optional[float] = _f(None, gt=100, lt=300)
    breadth_mm: Optional[float] = _f(None, gt=80, lt=250)
    height_scale: Optional[float] = _f(None, gt=0.5, lt=1.5)
    deformation_mm: float = _f(0.0, ge=0, le=20)
    deformation_width_mm: float = _f(40.0, gt=0)
    deformation_seed: int = 0


WALL_TEXTURES = ("noise", "clutter")


@dataclass
class WallTextureConf:
    """What hangs on the wall behind the rig: ``noise``, a smooth mottled paint; ``clutter``, rectangles
    of random colours (posters, shelves, a door), each a flat patch of the wall's plane."""

    kind: str = _f(MISSING, choices=WALL_TEXTURES)
    scale_mm: float = _f(250.0, gt=0)    # the size of a blotch or a rectangle
    contrast: float = _f(0.5, ge=0, le=1)  # noise: the brightness varies by up to this fraction
    seed: int = 0


@dataclass
class SimSceneConf:
    camera_eye_R: list[float] = _f(MISSING, len=3)
    camera_target_R: list[float] = _f(MISSING, len=3)
    camera_up_R: list[float] = _f(MISSING, len=3)
    wall_distance_mm: float = _f(MISSING, gt=0)
    T_EF_H: list[float] = _f(MISSING, len=6)
    T_EF_CB: list[float] = _f(MISSING, len=6)
    head_subdivisions: int = _f(MISSING, ge=0, le=3)
    head: HeadConf = field(default_factory=HeadConf)
    skin_color: list[int] = _f(MISSING, len=3, ge=0, le=255)
    cap_color: list[int] = _f(MISSING, len=3, ge=0, le=255)
    electrode_color: list[int] = _f(MISSING, len=3, ge=0, le=255)
    wall_color: list[int] = _f(MISSING, len=3, ge=0, le=255)
    wall_texture: Optional[WallTextureConf] = None  # null: a flat wall of wall_color


@dataclass
class PhantomConf:
    """One phantom of a population: its head, and its cap's and skin's colours where they
    differ from the scene's. A capture session names it (``capture.sessions.<s>.phantom``)."""

    head: HeadConf = field(default_factory=HeadConf)
    skin_color: Optional[list[int]] = _f(None, len=3, ge=0, le=255)
    cap_color: Optional[list[int]] = _f(None, len=3, ge=0, le=255)
    electrode_color: Optional[list[int]] = _f(None, len=3, ge=0, le=255)


@dataclass
class DomainConf:
    """An appearance shift of the simulated rig: each key set replaces the rig's value in the sessions
    that name the domain (``capture.sessions.<s>.domains``); null keeps the rig's. The robot, the head's
    pose and shape and the electrodes stay as they are, so a shift changes what the camera sees and
    nothing of the truth."""

    skin_color: Optional[list[int]] = _f(None, len=3, ge=0, le=255)
    cap_color: Optional[list[int]] = _f(None, len=3, ge=0, le=255)
    electrode_color: Optional[list[int]] = _f(None, len=3, ge=0, le=255)
    wall_color: Optional[list[int]] = _f(None, len=3, ge=0, le=255)
    wall_texture: Optional[WallTextureConf] = None
    ambient: Optional[float] = _f(None, ge=0)                 # rig.sim.camera's lighting
    diffuse: Optional[float] = _f(None, ge=0)
    light_temperature_k: Optional[float] = _f(None, ge=1667, le=25000)
    camera_preset: Optional[str] = _f(None, choices=tuple(CAMERA_PRESETS))  # another camera at the same place
    depth_noise_base_mm: Optional[float] = _f(None, ge=0)     # and its depth noise
    depth_noise_mm_at_1m: Optional[float] = _f(None, ge=0)


@dataclass
class SimConf:
    frame_period_s: float = _f(MISSING, gt=0)
    robot: SimRobotConf = field(default_factory=SimRobotConf)
    camera: SimCameraConf = field(default_factory=SimCameraConf)
    scene: SimSceneConf = field(default_factory=SimSceneConf)
    phantoms: dict[str, PhantomConf] = field(default_factory=dict)  # name -> phantom; {}: the scene's one
    domains: Optional[dict[str, DomainConf]] = None  # name -> appearance shift; null: none


@dataclass
class RigConf:
    backend: str = _f(MISSING, choices=BACKENDS)
    camera: CameraConf = field(default_factory=CameraConf)
    limits: LimitsConf = field(default_factory=LimitsConf)
    sim: Optional[SimConf] = None
    robot: Optional[URConf] = None


@dataclass
class EegCapConf:
    """The EEG cap on the phantom: its electrodes by name (an MNE montage places them)."""

    name: str = MISSING
    montage: str = MISSING
    electrodes: list[str] = _f(MISSING, minlen=1)
    electrode_radius_mm: float = _f(MISSING, gt=0)
    electrode_height_mm: float = _f(MISSING, gt=0)
    cap_margin_mm: float = _f(MISSING, ge=0)


@dataclass
class CaptureConf(CaptureSettings):
    """``capture``: its settings declared with the algorithm (eegexp/capture/settings.py), and what the
    capture stage does beside them."""

    dry_run: bool = False  # print the checked plan and move nothing
    plan_file: Optional[str] = None  # a CSV of poses (x, y, z, rx, ry, rz; mm, rad) instead of sampling


@dataclass
class CalibrationConf(CalibrationSettings):
    """``calibration``: its settings declared with the algorithm (eegexp/calibration/settings.py), and the
    capture it reads."""

    capture_dir: str = MISSING


ELECTRODE_SOURCES = ("click", "views")        # eegexp.labels.views
PIXEL_METHODS = ("nearest", "project")
REFERENCE_MODES = ("one", "per_electrode")        # every electrode in one frame, or each in its own


@dataclass
class LabelsConf:
    reference_capture_dir: str = MISSING
    reference_frame: Optional[int] = _f(MISSING, ge=0)
    reference_mode: str = _f(MISSING, choices=REFERENCE_MODES)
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
    min_visible_fraction: float = _f(MISSING, ge=0, le=1)
    phantom: str = MISSING
    refine: RefineSettings = field(default_factory=RefineSettings)  # declared with the algorithm that uses it
    fused: FuseSettings = field(default_factory=FuseSettings)
    electrodes: str = _f(MISSING, choices=ELECTRODE_SOURCES)
    views: ViewSettings = field(default_factory=ViewSettings)
    pixel: str = _f(MISSING, choices=PIXEL_METHODS)
    workers: int = _f(MISSING, ge=1)
    fiducials: bool = MISSING  # NAS, LPA, RPA labelled and learned beside the electrodes (the head frame of localize)
    fiducial_views: Optional[int] = _f(MISSING, ge=1, le=50)  # the simulated digitizer takes the fiducials in this
    # many frames (null: the reference frame's alone); the phantom fuses them (its fiducials, the refined labels')
    digitizer_noise_mm: Optional[float] = _f(MISSING, ge=0)  # the simulated digitizer's error per axis (null: none)
    depth_offset: bool = MISSING  # the calibration's measured depth offset taken out of the depth the label stages read


@dataclass
class ModalityConf:
    name: str = _f(MISSING, choices=("rgb", "d", "rgbd"))   # its channels: eegexp.learn.inputs.in_chans


@dataclass
class TargetConf:
    name: str = _f(MISSING, choices=("2d", "3d"))           # its coordinates: eegexp.core.data.COORDS


@dataclass
class GridConf:
    archs: list[str] = _f(MISSING, minlen=1)
    modalities: list[str] = _f(MISSING, minlen=1, choices=("rgb", "d", "rgbd"))
    targets: list[str] = _f(MISSING, minlen=1, choices=("2d", "3d"))
    threads: int = _f(MISSING, ge=1)  # CPU threads of each training and evaluation job (the rules' threads)


@dataclass
class SplitConf:
    """A split of the grid's data: the capture sessions whose frames it holds."""

    sessions: list[str] = _f(MISSING, minlen=1)
    unseen: bool = False  # its phantoms are none of the training split's (checked)


@dataclass
class DatasetConf:
    capture_dir: str = MISSING
    labels: str = MISSING
    train_labels: str = MISSING
    split: Optional[str] = MISSING  # build this split of `splits` (its sessions from the layout) instead
    splits: dict[str, SplitConf] = field(default_factory=dict)  # train (the networks learn), test and more
    margin_px: int = _f(MISSING, ge=0)
    scale: float = _f(MISSING, gt=0, le=4)


@dataclass
class EvaluateConf:
    model: Optional[str] = MISSING
    dataset_dir: str = MISSING
    manual: str = MISSING
    captures: str = MISSING  # the sessions' folders: their truth, on the simulator
    latency_runs: int = _f(MISSING, ge=1)
    runtimes: list[str] = _f(MISSING, choices=RUNTIMES)  # on the CPU
    calibration_dataset_dir: str = MISSING      # the int8 runtimes: their ranges from these (training) frames
    calibration_frames: int = _f(MISSING, ge=1)
    split: str = MISSING  # the test split of dataset.splits evaluated (its files: metrics.{split}.json; test: metrics.json)


@dataclass
class ReportConf:
    runs_dir: str = MISSING
    calibration: str = MISSING
    label_quality: str = MISSING
    allow_missing: bool = MISSING
    workers: int = _f(MISSING, ge=1)


@dataclass
class TrackingConf:
    mlflow: bool = MISSING
    tensorboard: bool = MISSING
    uri: Optional[str] = MISSING
    experiment: Optional[str] = MISSING


@dataclass
class AnnotateUIConf:
    capture_dir: Optional[str] = MISSING
    mode: str = _f(MISSING, choices=("auto", "manual", "reference", "fiducials"))
    port: int = _f(MISSING, ge=0, le=65535)
    open_browser: bool = MISSING
    hints: Optional[str] = MISSING
    request_timeout_s: float = _f(MISSING, gt=0)  # a request must arrive in full within this
    fiducial_views: int = _f(MISSING, ge=1, le=50)  # the fiducials mode asks for each in this many frames


@dataclass
class PredictConf:
    model: Optional[str] = MISSING
    input: Optional[str] = MISSING
    depth: Optional[str] = MISSING
    camera: Optional[str] = MISSING
    frames: Optional[list[int]] = MISSING
    n_frames: int = _f(MISSING, ge=1)
    out: Optional[str] = MISSING
    onnx: Optional[str] = MISSING
    runtime: str = _f(MISSING, choices=("auto", *RUNTIMES))  # what runs the network
    calibration_dataset_dir: Optional[str] = MISSING  # the int8 runtimes' ranges: the run's training frames
    calibration_frames: int = _f(MISSING, ge=1)


@dataclass
class ExportConf:
    source: Optional[str] = MISSING
    frame: Optional[int] = _f(MISSING, ge=0)
    frame_of_reference: str = _f(MISSING, choices=("K", "head"))
    formats: list[str] = _f(MISSING, minlen=1)
    reference: str = MISSING
    reference_capture_dir: str = MISSING
    handeye: str = MISSING
    capture_dir: Optional[str] = MISSING


@dataclass
class LocalizeConf:
    sessions: list[str] = _f(MISSING)  # the DAG's montages: localize/{session}/
    run: str = MISSING
    model: Optional[str] = MISSING
    input: str = MISSING
    frames: Optional[list[int]] = MISSING
    source: str = _f(MISSING, choices=("network", "labels"))
    labels: Optional[str] = MISSING
    runtime: str = _f(MISSING, choices=("auto", *RUNTIMES))
    calibration_dataset_dir: Optional[str] = MISSING  # as predict's
    calibration_frames: int = _f(MISSING, ge=1)
    registration: str = _f(MISSING, choices=("images", "flange", "truth"))
    handeye: str = MISSING
    depth_offset: bool = MISSING  # localize.handeye's measured depth offset taken out of the session's depth
    fiducials: str = _f(MISSING, choices=("auto", "head", "marked", "none"))
    fiducials_file: Optional[str] = MISSING
    subject: Optional[str] = MISSING
    bids_session: Optional[str] = MISSING
    formats: list[str] = _f(MISSING, minlen=1)
    workers: int = _f(MISSING, ge=1)
    method: LocalizeSettings = field(default_factory=LocalizeSettings)  # declared with the algorithm


@dataclass
class AdaptConf:
    sessions: dict[str, str] = field(default_factory=dict)  # the DAG's: a shifted session -> the split it is tested on
    runs: list[str] = _f(MISSING)                # the grid's runs adapted
    ks: list[int] = _f(MISSING, ge=1)            # the DAG's k of adapted and scratch
    modes: list[str] = _f(MISSING, choices=ADAPT_MODES)
    source: Optional[str] = MISSING              # a model.pt (null: runs/{run_name}/model.pt)
    capture_dir: str = MISSING
    manual: str = MISSING
    labels: str = MISSING
    method: AdaptSettings = field(default_factory=AdaptSettings)  # declared with the algorithm


@dataclass
class Config:
    experiment_name: str = MISSING
    seed: int = _f(MISSING, ge=0)
    session: str = MISSING  # a session of capture.sessions (checked)
    out_dir: str = MISSING
    run_name: str = MISSING
    weights_dir: Optional[str] = MISSING
    replay_dir: Optional[str] = MISSING
    grid: GridConf = field(default_factory=GridConf)
    dataset: DatasetConf = field(default_factory=DatasetConf)
    evaluate: EvaluateConf = field(default_factory=EvaluateConf)
    report: ReportConf = field(default_factory=ReportConf)
    tracking: TrackingConf = field(default_factory=TrackingConf)
    annotate_ui: AnnotateUIConf = field(default_factory=AnnotateUIConf)
    predict: PredictConf = field(default_factory=PredictConf)
    export: ExportConf = field(default_factory=ExportConf)
    localize: LocalizeConf = field(default_factory=LocalizeConf)
    adapt: AdaptConf = field(default_factory=AdaptConf)
    paths: PathsConf = field(default_factory=PathsConf)
    rig: RigConf = field(default_factory=RigConf)
    eeg_cap: EegCapConf = field(default_factory=EegCapConf)
    capture: CaptureConf = field(default_factory=CaptureConf)
    calibration: CalibrationConf = field(default_factory=CalibrationConf)
    labels: LabelsConf = field(default_factory=LabelsConf)
    model: ModelSettings = MISSING  # declared with the learning code; conf/model/ chooses one
    modality: ModalityConf = field(default_factory=ModalityConf)
    target: TargetConf = field(default_factory=TargetConf)
    train: TrainSettings = field(default_factory=TrainSettings)


def optional_dataclass(tp) -> type | None:
    """The dataclass of a field typed ``X`` or ``Optional[X]`` with X a dataclass, else None."""
    if dataclasses.is_dataclass(tp):
        return tp
    args = [a for a in typing.get_args(tp) if a is not type(None)]
    return args[0] if len(args) == 1 and dataclasses.is_dataclass(args[0]) else None


def dict_of_dataclass(tp) -> type | None:
    """The dataclass X of a field typed ``dict[str, X]`` or ``Optional[dict[str, X]]`` (named sections:
    sessions, splits), else None."""
    args = [a for a in typing.get_args(tp) if a is not type(None)]
    if typing.get_origin(tp) is not dict and len(args) == 1:
        tp = args[0]
    if typing.get_origin(tp) is dict:
        args = typing.get_args(tp)
        return args[1] if len(args) == 2 and dataclasses.is_dataclass(args[1]) else None
    return None


def _resolve_types(schema: type) -> None:
    # dataclass field types are strings under `from __future__ import annotations`
    hints = typing.get_type_hints(schema)
    for f in dataclasses.fields(schema):
        f.type = hints[f.name]
        inner = optional_dataclass(f.type) or dict_of_dataclass(f.type)
        if inner is not None:
            _resolve_types(inner)


_resolve_types(Config)
ConfigStore.instance().store(name="eegexp_schema", node=Config)
