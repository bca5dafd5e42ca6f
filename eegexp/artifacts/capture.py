"""A capture session on disk (``capture/{session}/``): frames, poses, camera model, rig record,
journal, and on the simulator its truth.

Written by the capture stage (or recorded by any other tool in this layout and replayed);
read by calibration, annotation, labels, dataset, predict, the replay rig and the simulated
annotators.
"""

from __future__ import annotations

import functools
import json
import os
from pathlib import Path

import numpy as np
import pandas as pd
from pydantic import PositiveInt, ValidationInfo, field_validator

from ..core import geometry as geo
from ..core.camera import RGBDCamera
from ..core.data import SessionFrames, table_poses, to_array
from ..core.errors import ArtifactError
from ..core.io import atomic_write_text, read_csv, read_json, read_png, write_csv, write_json, write_png
from .jsonfiles import Finite, Positive, Rigid, Strict, fixed, read_model
from .layout import CaptureDir
from .spec import Column, FileSpec, Key, pose_columns
from .tables import check_table

POSE = pose_columns()
POSE_COLUMNS = [c.name for c in POSE]

FRAMES = FileSpec(
    "capture/{session}/frames.csv",
    "One row per captured frame, in capture order: the timestamps and the flange pose the robot reported.",
    columns=(
        Column("frame", "int", "", "frame number: 0, 1, 2, ... (names the PNGs)"),
        Column("t_color", "float", "s", "color image time on the session clock"),
        Column("t_depth", "float", "s", "depth image time on the session clock"),
        Column("t_pose", "float", "s", "time of the pose sample"),
        *POSE,
    ),
    writer="capture",
    unique=("frame",),
    increasing="frame",
)
FRAME_COLUMNS = FRAMES.column_names

FRAME_PNGS = FileSpec(
    "capture/{session}/frames/{frame:06d}_{color,depth}.png",
    "The images of a frame: `_color.png` 8-bit RGB as the color camera gives it; `_depth.png` "
    "uint16 z-depth in mm in the depth camera K, 0 = no measurement. Each is read checked against its camera "
    "in camera.json: its size, bit depth and channels.",
    writer="capture",
)

CAMERA = FileSpec(
    "capture/{session}/camera.json",
    "The RGB-D camera model: intrinsics of the depth camera K and the color camera C, the extrinsic "
    "`T_K_C` (color-camera points into K, mm).",
    keys=(
        Key("name", "str", "camera model or device"),
        Key("depth", "object", "K: width, height (px), fx, fy (positive), cx, cy (px, inside the image), dist "
            "(OpenCV k1, k2, p1, p2, k3; finite)"),
        Key("color", "object", "C: the same fields"),
        Key("T_K_C", "4x4 list", "color camera C in K (mm)"),
        Key("units", "str", "\"mm\"", required=False),
    ),
    writer="capture",
)

RIG = FileSpec(
    "capture/{session}/rig.json",
    "What captured the session: the backend, software versions and the config that decided the frames.",
    keys=(
        Key("backend", "str", "sim, ur or replay"),
        Key("session", "str", "calib, train or test"),
        Key("n_frames", "int", "frames captured"),
        Key("plan", "str", "fingerprint of the plan, rig config and (simulator) its code"),
        Key("mode", "str", "stop_and_go or continuous"),
        Key("versions", "object", "eegexp, python, numpy, opencv, open3d, mne"),
        Key("config", "object", "seed, rig, eeg_cap, checkerboard, session, workspace as composed"),
        Key("camera", "str", "the camera's name (hardware, replay)", required=False),
        Key("clock", "object", "UR: controller-to-computer clock mapping", required=False),
    ),
    writer="capture",
)

JOURNAL = FileSpec(
    "capture/{session}/journal.jsonl",
    "Capture progress, one JSON line per frame after a header line `{\"plan\": fingerprint}`; a frame is "
    "journaled only once its PNGs are on disk and linked into `.kept/` (hard links: a second name, no copy), so "
    "a rerun resumes after the last line, the images taken back from `.kept/` where Snakemake removed the "
    "`frames/` folder (a declared output) of a failed or killed capture.",
    writer="capture",
)

TRUTH_POSES = FileSpec(
    "capture/{session}/truth/poses.csv",
    "Simulator only (read by the simulated annotators and tests): the true flange pose and object pose per frame.",
    columns=(Column("frame", "int", "", "frame number"), *pose_columns("", "R", "EF (true)"),
             *pose_columns("K_", "K", "H (head) or T_K_CB (checkerboard)")),
    writer="capture",
)
TRUTH_ELECTRODES = FileSpec(
    "capture/{session}/truth/electrodes.csv",
    "Simulator only: the true electrode centres of every frame.",
    columns=(
        Column("frame", "int", "", "frame number"),
        Column("electrode", "str", "", "electrode name"),
        Column("x", "float", "mm", "centre in K"), Column("y", "float", "mm", "centre in K"),
        Column("z", "float", "mm", "centre in K"),
        Column("u", "float", "px", "projection (column) in the depth image"),
        Column("v", "float", "px", "projection (row)"),
        Column("visible", "bool", "", "unoccluded and facing the camera"),
        Column("cos_view", "float", "", "cosine between the electrode's normal and the line of sight"),
    ),
    writer="capture",
)
TRUTH_STATIC = FileSpec(
    "capture/{session}/truth/static.json",
    "Simulator only: what holds for the whole session.",
    keys=(
        Key("target", "str", "head or checkerboard"),
        Key("T_R_K", "4x4 list", "the true camera pose in the robot base (mm)"),
        Key("T_K_C", "4x4 list", "the true color-camera extrinsic"),
        Key("depth_camera", "object", "the true depth intrinsics"),
        Key("units", "str", "\"mm\""),
        Key("T_EF_H", "4x4 list", "head: the head in the flange frame", required=False),
        Key("electrode_names", "list", "head: the cap's electrodes", required=False),
        Key("electrodes_H", "list", "head: electrode centres in H (mm)", required=False),
        Key("fiducial_names", "list", "head: NAS, LPA, RPA", required=False),
        Key("fiducials_H", "list", "head: fiducials in H (mm)", required=False),
        Key("phantom", "str | null", "head: the session's phantom (rig.sim.phantoms; null: the scene's own)",
            required=False),
        Key("head", "object", "head: the phantom's shape (its rig.sim.phantoms entry, or rig.sim.scene.head): "
            "scale (x, y, z of H, about its centre), "
            "extents_mm (cranial breadth, length, height above the Fpz-T7-T8-Oz plane), deformation_mm, "
            "deformation_seed", required=False),
        Key("domains", "list", "head: the appearance shifts the session films (capture.sessions.<s>.domains, "
            "rig.sim.domains), in order; absent: none", required=False),
        Key("T_EF_CB", "4x4 list", "checkerboard: the board in the flange frame", required=False),
        Key("corners_CB", "list", "checkerboard: inner corners in CB (mm)", required=False),
    ),
    writer="capture",
)

PLAN = FileSpec(
    "capture.plan_file (anywhere)",
    "A plan of flange poses to capture instead of sampled ones: one row per pose, in order.",
    columns=pose_columns(),
)

class Intrinsics(Strict):
    """One camera of camera.json: image size (px), focal lengths (positive) and principal point (inside
    the image; px), OpenCV distortion (k1, k2, p1, p2, k3, finite; required: a missing one would silently
    be zero)."""

    width: PositiveInt
    height: PositiveInt
    fx: Positive
    fy: Positive
    cx: Finite
    cy: Finite
    dist: fixed(5)

    @field_validator("cx", "cy")
    @classmethod
    def _inside_the_image(cls, v: float, info: ValidationInfo) -> float:
        size = info.data.get("width" if info.field_name == "cx" else "height")
        if size is not None and not 0 <= v <= size:
            raise ValueError(f"the principal point must lie inside the image (0 to {size} px)")
        return v


class CameraFile(Strict):
    name: str = "rgbd"
    depth: Intrinsics
    color: Intrinsics
    T_K_C: Rigid


SPECS = (FRAMES, FRAME_PNGS, CAMERA, RIG, JOURNAL, TRUTH_POSES, TRUTH_ELECTRODES, TRUTH_STATIC, PLAN)


def session(folder: str | Path | CaptureDir) -> CaptureDir:
    return folder if isinstance(folder, CaptureDir) else CaptureDir(Path(folder))


# --- frames -------------------------------------------------------------------------------------

def read_frames(folder: str | Path | CaptureDir, columns: list[str] | None = None, images: bool = True) -> pd.DataFrame:
    """``frames.csv`` of a session, checked (:data:`FRAMES`: every value finite, frame numbers unique and
    increasing), with the given columns required (default: all); with ``images`` every frame's two
    PNGs must be on disk."""
    cd = session(folder)
    spec = FRAMES if columns is None else FRAMES.subset(columns)
    df = check_table(read_csv(cd.frames_csv), spec, cd.frames_csv)
    if images:
        for f in df["frame"]:
            for png in cd.frame_pngs(int(f)):
                if not png.exists():
                    raise ArtifactError(f"{cd.frames_csv}: frame {int(f)} has no image {png.name} in {cd.frames_dir}")
    return df


def write_frames(folder: str | Path | CaptureDir, frames: pd.DataFrame) -> Path:
    return write_csv(session(folder).frames_csv, frames[FRAME_COLUMNS])


def frame_ids(folder: str | Path | CaptureDir) -> list[int]:
    return [int(f) for f in read_frames(folder, ["frame"])["frame"]]


def poses(frames: pd.DataFrame, prefix: str = "") -> np.ndarray:
    """The poses (F, 4, 4) of a table's pose columns (mm, rotation vectors on disk)."""
    return table_poses(frames, prefix)


def pose_of(frames: pd.DataFrame, frame: int, where: str) -> np.ndarray:
    """``T_R_EF`` (4, 4) of one frame of a ``frames.csv`` table."""
    row = frames.loc[frames["frame"] == frame]
    if row.empty:
        raise ArtifactError(f"{where}: frame {frame} is not in the session")
    return poses(row)[0]


def session_frames(folder: str | Path | CaptureDir) -> SessionFrames:
    """A session as the algorithms take it: ``frames.csv`` read and checked, the camera, the frames'
    image readers bound to the folder."""
    cd = session(folder)
    frames = read_frames(cd)
    camera = read_camera(cd)
    return SessionFrames(cd.path.name, frames["frame"].to_numpy(), frames[POSE_COLUMNS].to_numpy(dtype=float),
                         camera, functools.partial(read_depth, cd.path, camera=camera),
                         functools.partial(read_color, cd.path, camera=camera), functools.partial(_depth_name, cd.path))


def recording_frames(folder: str | Path | CaptureDir) -> SessionFrames:
    """A recording without robot poses (a handheld camera's: ``camera.json`` and ``frames/`` with both PNGs of
    each frame, no ``frames.csv``) as a session: its frames those with both images, by number; its poses NaN."""
    cd = session(folder)
    if not cd.frames_dir.is_dir():
        raise ArtifactError(f"{cd.path}: no frames.csv and no frames/ folder: not an RGB-D session or recording")
    ids = sorted(int(p.name.split("_")[0]) for p in cd.frames_dir.glob("*_color.png")
                 if p.name.split("_")[0].isdigit() and cd.depth_png(int(p.name.split("_")[0])).exists())
    if not ids:
        raise ArtifactError(f"{cd.frames_dir}: no frame with both images (NNNNNN_color.png and NNNNNN_depth.png)")
    camera = read_camera(cd)
    return SessionFrames(cd.path.name, np.array(ids), np.full((len(ids), 6), np.nan), camera,
                         functools.partial(read_depth, cd.path, camera=camera),
                         functools.partial(read_color, cd.path, camera=camera), functools.partial(_depth_name, cd.path))


def _depth_name(folder: Path, frame: int) -> str:
    return str(CaptureDir(folder).depth_png(frame))


def pose_table(T: np.ndarray, prefix: str = "") -> dict[str, np.ndarray]:
    """Pose columns (name -> values) of poses (F, 4, 4) or on-disk poses (F, 6)."""
    T = np.asarray(T, dtype=float)
    p = geo.T_to_pose(T) if T.shape[-2:] == (4, 4) else T.reshape(-1, 6)
    return {prefix + c: p[:, k] for k, c in enumerate(POSE_COLUMNS)}


def read_color(folder: str | Path | CaptureDir, frame: int, camera: RGBDCamera | None = None) -> np.ndarray:
    """A frame's colour image, RGB uint8, checked against the session's colour camera (``camera``, or
    its ``camera.json`` read)."""
    camera = camera or read_camera(folder)
    return read_png(session(folder).color_png(frame), color=True, shape=camera.color.shape)


def read_depth(folder: str | Path | CaptureDir, frame: int, camera: RGBDCamera | None = None) -> np.ndarray:
    """A frame's depth image, uint16 mm, checked against the session's depth camera."""
    camera = camera or read_camera(folder)
    return read_png(session(folder).depth_png(frame), color=False, shape=camera.depth.shape)


def read_image(path: str | Path, color: bool, camera: RGBDCamera) -> np.ndarray:
    """A frame PNG anywhere (predict's input): RGB uint8 (``color``) or depth uint16 mm, of ``camera``'s size."""
    return read_png(path, color=color, shape=(camera.color if color else camera.depth).shape)


def write_image(path: Path, image: np.ndarray, compression: int) -> Path:
    """A frame's color (H, W, 3) uint8 or depth (H, W) uint16 mm as PNG, atomically."""
    return write_png(path, image, compression)


def read_plan(path: str | Path) -> np.ndarray:
    """The poses ``T_R_EF`` (F, 4, 4) of a plan file (:data:`PLAN`), all finite."""
    return poses(check_table(read_csv(path), PLAN, path))


# --- camera, rig ---------------------------------------------------------------------------------

def read_camera(path: str | Path | CaptureDir) -> RGBDCamera:
    """The camera model of a session folder (or of a ``camera.json`` path)."""
    p = session(path).camera_json if not str(path).endswith(".json") else Path(path)
    if not p.exists():
        raise ArtifactError(f"{p}: camera file not found")
    return RGBDCamera.from_dict(read_model(p, CameraFile).model_dump(), str(p))


def write_camera(folder: str | Path | CaptureDir, camera: RGBDCamera) -> Path:
    return write_json(session(folder).camera_json, camera.to_dict())


def write_rig(folder: str | Path | CaptureDir, record: dict) -> Path:
    RIG.require_keys(record, session(folder).rig_json, "the rig record")
    return write_json(session(folder).rig_json, record)


# --- journal ---------------------------------------------------------------------------------------

def read_journal_lines(folder: str | Path | CaptureDir) -> tuple[dict, list[str]]:
    """The journal's header (``{}`` where absent or torn) and its frame lines, unparsed."""
    path = session(folder).journal
    if not path.exists():
        return {}, []
    lines = path.read_text().splitlines()
    try:
        head = json.loads(lines[0]) if lines else {}
    except json.JSONDecodeError:
        head = {}
    return head, lines[1:]


def append_journal(journal, row: dict) -> None:
    """One frame's line on an open journal (``open(CaptureDir.journal, "a")``), on disk before returning."""
    journal.write(json.dumps(row) + "\n")
    journal.flush()
    os.fsync(journal.fileno())


def write_journal(folder: str | Path | CaptureDir, head: dict, rows: list[dict]) -> Path:
    text = json.dumps(head) + "\n" + "".join(json.dumps(r) + "\n" for r in rows)
    return atomic_write_text(session(folder).journal, text)


def keep_frames(folder: str | Path | CaptureDir, frames) -> None:
    """The images of ``frames`` linked into ``.kept/`` (:attr:`CaptureDir.kept_dir`; no copy): the frames
    folder is a declared output, which Snakemake removes where a capture fails or is killed, and what a
    capture took is what its rerun resumes from."""
    cd = session(folder)
    cd.kept_dir.mkdir(exist_ok=True)
    for i in frames:
        for p in cd.frame_pngs(i):
            q = cd.kept_dir / p.name
            if q.exists() and os.path.samefile(p, q):
                continue
            q.unlink(missing_ok=True)
            os.link(p, q)


def restore_frames(folder: str | Path | CaptureDir, frames) -> int:
    """How many of ``frames`` (in order) have their images, those missing from the frames folder linked back
    from ``.kept/``: the journal's frames up to the first whose images are in neither."""
    cd = session(folder)
    cd.frames_dir.mkdir(parents=True, exist_ok=True)
    for n, i in enumerate(frames):
        for p in cd.frame_pngs(i):
            q = cd.kept_dir / p.name
            if p.exists():
                continue
            if not q.exists():
                return n
            os.link(q, p)
    return len(frames)


def forget_kept(folder: str | Path | CaptureDir) -> None:
    """``.kept/`` emptied: a capture of another plan starts."""
    cd = session(folder)
    if cd.kept_dir.is_dir():
        for q in cd.kept_dir.iterdir():
            q.unlink()


# --- truth (simulator) ----------------------------------------------------------------------------

def read_truth_static(folder: str | Path | CaptureDir) -> dict | None:
    path = session(folder).truth_static
    return read_json(path) if path.exists() else None


def read_truth_poses(folder: str | Path | CaptureDir) -> pd.DataFrame:
    path = session(folder).truth_poses
    return check_table(read_csv(path), TRUTH_POSES, path)


def read_truth_electrodes(folder: str | Path | CaptureDir, columns: list[str] | None = None) -> pd.DataFrame:
    path = session(folder).truth_electrodes
    if not path.exists():
        raise ArtifactError(
            f"{path}: no simulator truth here, so no simulated annotation can be made; annotate "
            "this session by hand (the annotation tool writes annotations/*.{json,csv})"
        )
    spec = TRUTH_ELECTRODES if columns is None else TRUTH_ELECTRODES.subset(columns)
    return check_table(read_csv(path), spec, path)


def truth_targets(captures: str | Path, sessions: list[str], frames, names: list[str],
                  cols: list[str]) -> np.ndarray | None:
    """The simulator's truth for each row of a dataset (its capture session ``sessions[i]`` under ``captures``,
    its frame ``frames[i]``): (rows, len(names), len(cols)), the columns of truth/electrodes.csv (u, v: the
    session's image pixels; x, y, z: K of the frame, mm), NaN for a name the truth has not (a fiducial).
    None where a session has no truth (a real rig's)."""
    sessions, frames = np.asarray(sessions), np.asarray(frames)
    out = np.full((len(frames), len(names), len(cols)), np.nan)
    for s in dict.fromkeys(sessions.tolist()):
        cd = CaptureDir(Path(captures) / s)
        if not cd.has_truth:
            return None
        rows = np.flatnonzero(sessions == s)
        truth = read_truth_electrodes(cd, ["frame", "electrode", *cols])
        missing = sorted(set(frames[rows].tolist()) - set(truth["frame"].tolist()))
        if missing:
            raise ArtifactError(f"{cd.truth_electrodes}: frame(s) {missing[:5]} missing")
        out[rows] = to_array(truth, frames[rows], names, cols)
    return out


def write_truth(folder: str | Path | CaptureDir, static: dict, poses_df: pd.DataFrame,
                electrodes: pd.DataFrame | None) -> None:
    cd = session(folder)
    write_json(cd.truth_static, static)
    write_csv(cd.truth_poses, poses_df[TRUTH_POSES.column_names])
    if electrodes is not None:
        write_csv(cd.truth_electrodes, electrodes[TRUTH_ELECTRODES.column_names])
