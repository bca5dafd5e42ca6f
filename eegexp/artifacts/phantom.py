"""The phantom's model and each frame's registration to it (``labels/phantom/``,
``labels/{session}.registration.csv``).

The model frame M is the flange frame EF as the calibration sees it at the reference frame's pose
(``T_EF_K_ref = inv(T_R_EF_ref) T_R_K``): where eq. (1) puts the clicked electrodes. Everything the
refinement needs lives in it: the surface, the electrodes, the fiducials, each frame's pose.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Literal

import numpy as np
import pandas as pd
from pydantic import NonNegativeFloat, NonNegativeInt

from ..core.data import PhantomModel
from ..core.errors import ArtifactError
from ..core.io import read_csv, write_csv, write_json
from .jsonfiles import Finite, Strict, read_model
from .spec import Column, FileSpec, Key, pose_columns
from .tables import check_table

MODEL = FileSpec(
    "labels/phantom/model.ply",
    "The phantom's surface in the model frame M (mm): points with normals (outwards) and colors, a PLY "
    "point cloud (Open3D's `read_point_cloud`). Another phantom's, from its own annotated session, "
    "is in `labels/phantom.{session}/`, with its phantom.json.",
    writer="phantom",
    notes=("labels.refine.model = reference: the reference frame's cropped cloud; fused: a TSDF of "
           "labels.fused.frames training frames at their registered poses.",),
)

ELECTRODES = FileSpec(
    "labels/phantom/phantom.json",
    "The electrodes (and fiducials) in the model frame M, where they came from, and what the model "
    "frames' registrations say of the calibration.",
    keys=(
        Key("model", "str", "reference or fused"),
        Key("source", "str", "click (the reference annotation) or views (estimated from many frames)"),
        Key("T_EF_K_ref", "4x4 list", "the model frame M from the reference frame's K: inv(T_R_EF_ref) T_R_K"),
        Key("electrodes", "list[object]", "name, x, y, z (M, mm), normal, click_x/y/z (the click in M: eq. (1), or "
            "for a reference that spans frames, through the marked frame's registered pose), moved_mm, n_views, "
            "spread_mm, dome_mm, marked_frame, carried_by (reference frame, registration, or calibration where "
            "that frame's registration was not accepted); with views, view_normal (the normal its views were "
            "chosen by: the fused surface's under the click, or the click's) and view_min_cos (how face-on its "
            "views had to be: labels.views.min_cos, or fallback_min_cos for an electrode few frames face)"),
        Key("fiducials", "list[object]", "name, x, y, z (M, mm): the reference's NAS, LPA, RPA, where it has them; "
            "marked in more frames (reference.json's fiducial_views), each carried by its frame's registration, "
            "their median, with n_views, spread_mm and the frames used: what the refined labels' fiducials are",
            required=False),
        Key("model_points", "int", "points of model.ply"),
        Key("frames", "object", "frame numbers of the training session: fused, views"),
        Key("calibration_check", "object", "T_R_K solved again from the registered poses (Y A_j = B_j X), and "
            "how far it is from the calibration's (and, on the simulator, from the truth)", required=False),
    ),
    writer="phantom",
)

REGISTRATION = FileSpec(
    "labels/{session}.registration.csv",
    "One row per frame: its registration to the phantom model, the pose its labels use, and why a frame "
    "kept eq. (2)'s.",
    columns=(
        Column("frame", "int", "", "frame number"),
        Column("method", "str", "", "labels.refine.method: none, icp or colored"),
        Column("accepted", "bool", "", "the labels use the refined pose"),
        Column("reason", "str", "", "why not: off (no refinement), no_depth, fitness, coverage, rmse or "
               "correction; empty when accepted", nullable=True),
        Column("fitness", "float", "", "share of the frame's cropped points matched", nullable=True),
        Column("coverage", "float", "", "share of the model's camera-facing points matched", nullable=True),
        Column("rmse_mm", "float", "mm", "inlier RMSE", nullable=True),
        Column("n_points", "int", "", "cropped points (voxel-averaged)"),
        Column("correction_mm", "float", "mm", "the farthest an electrode moved from eq. (2)"),
        Column("correction_deg", "float", "deg", "the correction's rotation"),
        Column("rotation_from_reference_deg", "float", "deg", "the flange's rotation from the reference pose"),
        *pose_columns("", "M", "K"),
    ),
    writer="labels",
    unique=("frame",),
    notes=("The pose columns are the labels' `T_M_K` (refined, or eq. (2)'s where not accepted).",),
)

SPECS = (MODEL, ELECTRODES, REGISTRATION)
REGISTRATION_COLUMNS = REGISTRATION.column_names


class PhantomElectrode(Strict):
    name: str
    x: Finite
    y: Finite
    z: Finite
    normal: list[Finite]
    click_x: Finite
    click_y: Finite
    click_z: Finite
    moved_mm: NonNegativeFloat
    n_views: NonNegativeInt
    spread_mm: Finite | None = None
    dome_mm: Finite | None = None
    marked_frame: int | None = None  # absent in the phantom files of older versions
    carried_by: Literal["reference frame", "registration", "calibration"] | None = None
    view_normal: list[Finite] | None = None  # labels.electrodes views: the normal its views were chosen by
    view_min_cos: Finite | None = None  # and how face-on they had to be


class PhantomFiducial(Strict):
    name: str
    x: Finite
    y: Finite
    z: Finite
    n_views: NonNegativeInt | None = None  # fused from marks in this many frames; None: the reference frame's
    spread_mm: NonNegativeFloat | None = None
    frames: list[int] | None = None


class PhantomFile(Strict):
    model: Literal["reference", "fused"]
    source: Literal["click", "views"]
    T_EF_K_ref: list[list[Finite]]
    electrodes: list[PhantomElectrode]
    fiducials: list[PhantomFiducial] = []
    model_points: NonNegativeInt
    frames: dict


def write_phantom(folder: Path, model, record: dict) -> None:
    """model.ply (atomically: a temp file renamed) and phantom.json."""
    import open3d as o3d

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    tmp = folder / f".model.{os.getpid()}.tmp.ply"
    if not o3d.io.write_point_cloud(str(tmp), model.o3d(), write_ascii=False):
        raise ArtifactError(f"{tmp}: Open3D could not write the model")
    os.replace(tmp, folder / "model.ply")
    write_json(folder / "phantom.json", record)


def read_phantom(folder: str | Path, names: list[str] | None = None):
    """(PhantomModel, record): model.ply and phantom.json, checked; with ``names`` the electrodes are the cap's,
    in its order (``record["points"]`` (N, 3), ``record["normals"]`` (N, 3), M)."""
    import open3d as o3d

    folder = Path(folder)
    path = folder / "phantom.json"
    rec = read_model(path, PhantomFile)
    ply = folder / "model.ply"
    if not ply.exists():
        raise ArtifactError(f"{ply}: not found (run the phantom stage)")
    pc = o3d.io.read_point_cloud(str(ply))
    if len(pc.points) == 0 or not pc.has_normals():
        raise ArtifactError(f"{ply}: no points with normals")
    els = {e.name: e for e in rec.electrodes}
    order = list(names) if names is not None else list(els)
    missing = [n for n in order if n not in els]
    if missing:
        raise ArtifactError(f"{path}: electrode(s) {missing} missing")
    out = rec.model_dump()
    out["points"] = np.array([[els[n].x, els[n].y, els[n].z] for n in order])
    out["normals"] = np.array([els[n].normal for n in order], dtype=float)
    out["names"] = order
    return PhantomModel.from_o3d(pc, rec.model), out


def write_registration(path: str | Path, df: pd.DataFrame) -> Path:
    return write_csv(path, df[REGISTRATION_COLUMNS])


def read_registration(path: str | Path) -> pd.DataFrame:
    path = Path(path)
    if not path.exists():
        raise ArtifactError(f"{path}: not found (run the labels stage)")
    return check_table(read_csv(path), REGISTRATION, path)
