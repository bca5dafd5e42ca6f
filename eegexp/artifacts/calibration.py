"""The calibration's artifacts (``calibration/``): the hand-eye result and its reports."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pandas as pd
from pydantic import model_validator

from ..core.errors import ArtifactError
from ..core.io import read_csv, write_csv, write_json
from .jsonfiles import Finite, Rigid, Strict, read_model
from .spec import Column, FileSpec, Key, pose_columns
from .tables import check_table

# where a metre/millimetre mix-up cannot hide: the camera sits 0.1-10 m from the robot base (a
# position in metres reads as < 10, in micrometres as > 1e4 mm), the board within 2 m of the flange
CAMERA_DISTANCE_MM = (100.0, 10_000.0)
BOARD_DISTANCE_MM = 2_000.0

HANDEYE = FileSpec(
    "calibration/handeye.json",
    "The selected method's robot-camera calibration and what it was solved from.",
    keys=(
        Key("method", "str", "qr24, qr24_refine, shah or li"),
        Key("selected_by", "str", "why this method (lowest held-out error, or calibration.select)"),
        Key("T_R_K", "4x4 list", "the depth camera K in the robot base R (mm)"),
        Key("T_EF_CB", "4x4 list", "the checkerboard CB in the flange frame EF (mm)"),
        Key("units", "str", "\"mm\""),
        Key("pairs", "object", "frame numbers: solve, eval (held out), dropped (with the reason)"),
        Key("depth", "object or null", "the depth camera's offset over the usable frames' boards: offset_mm (how "
            "far the depth reads beyond the board's plane as PnP puts it, the mean of the frames' medians), "
            "stderr_mm, frames; null where no board showed enough depth", required=False),
        Key("errors", "object", "per method: the row of report.csv"),
        Key("methods", "object", "per method: its T_R_K and T_EF_CB"),
    ),
    writer="calibrate",
)

REPORT = FileSpec(
    "calibration/report.csv",
    "One row per method: held-out errors (the board pose through the robot vs the detected one).",
    columns=(
        Column("method", "str", "", "qr24, qr24_refine, shah, li"),
        Column("n_solve", "int", "", "solving pairs"),
        Column("n_eval", "int", "", "held-out pairs"),
        Column("position_mm_mean", "float", "mm", "held-out position error, mean"),
        Column("position_mm_std", "float", "mm", "... and its standard deviation"),
        Column("rotation_deg_mean", "float", "deg", "held-out rotation error, mean"),
        Column("rotation_deg_std", "float", "deg", "... and its standard deviation"),
        Column("corner_px_mean", "float", "px", "held-out corner reprojection error, mean"),
        Column("corner_px_std", "float", "px", "... and its standard deviation"),
        Column("selected", "bool", "", "the method handeye.json holds"),
    ),
    writer="calibrate",
    notes=("On the simulator also `truth_T_R_K_mm`, `truth_T_R_K_deg`, `truth_T_EF_CB_mm`, `truth_T_EF_CB_deg`: "
           "the solved transforms against the true ones.",),
)

DETECTIONS = FileSpec(
    "calibration/detections.csv",
    "One row per calibration frame: whether the board was found, its PnP pose and how the frame was used.",
    columns=(
        Column("frame", "int", "", "frame number"),
        Column("found", "bool", "", "checkerboard detected"),
        Column("reprojection_px", "float", "px", "PnP reprojection RMS (empty: not found)", nullable=True),
        Column("reason", "str", "", "why the frame was dropped (empty: used)", nullable=True),
        Column("depth_offset_mm", "float", "mm", "median of measured minus expected depth over the board's inner "
               "corners (empty: not found, or under 200 depth pixels)", nullable=True),
        Column("depth_pixels", "int", "", "the depth pixels that median is of"),
        *(dataclasses.replace(c, nullable=True) for c in pose_columns("K_", "K", "CB")),  # empty: not found
        *pose_columns(),
        Column("use", "str", "", "solve, eval or dropped"),
    ),
    writer="calibrate",
)

SPECS = (HANDEYE, REPORT, DETECTIONS)


class DepthRecord(Strict):
    """handeye.json's ``depth``: the depth camera's offset measured on the boards."""

    offset_mm: Finite
    stderr_mm: Finite | None = None
    frames: int


class HandEyeFile(Strict):
    """handeye.json's transforms, rigid, in mm (checked to be plausible for a robot and a camera), and the
    depth's offset where it was measured."""

    T_R_K: Rigid
    T_EF_CB: Rigid
    depth: DepthRecord | None = None

    @model_validator(mode="after")
    def _units(self):
        d = float(np.linalg.norm(np.asarray(self.T_R_K)[:3, 3]))
        lo, hi = CAMERA_DISTANCE_MM
        if not lo <= d <= hi:
            raise ValueError(f"T_R_K puts the camera {d:.6g} mm from the robot base; it must lie within "
                             f"{lo:g}-{hi:g} mm (a translation in metres or micrometres is outside)")
        b = float(np.linalg.norm(np.asarray(self.T_EF_CB)[:3, 3]))
        if b > BOARD_DISTANCE_MM:
            raise ValueError(f"T_EF_CB puts the board {b:.6g} mm from the flange; it must lie within "
                             f"{BOARD_DISTANCE_MM:g} mm (a translation in another unit?)")
        return self


def write_handeye(path: str | Path, handeye: dict) -> Path:
    HANDEYE.require_keys(handeye, path, "the calibration")
    return write_json(path, handeye)


def read_handeye(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """``(T_R_K, T_EF_CB)`` (mm) from a handeye.json: finite, rigid, and at distances a unit mix-up
    would leave (:data:`CAMERA_DISTANCE_MM`, :data:`BOARD_DISTANCE_MM`)."""
    m = read_model(path, HandEyeFile)
    return np.asarray(m.T_R_K, dtype=float), np.asarray(m.T_EF_CB, dtype=float)


def read_depth_offset(path: str | Path) -> float | None:
    """handeye.json's measured depth offset (mm): how far the depth camera reads beyond the boards' planes;
    None where the file has none (no board showed enough depth, or written before the offset was measured)."""
    depth = read_model(path, HandEyeFile).depth
    return None if depth is None else float(depth.offset_mm)


def depth_offset_for(path: str | Path, key: str) -> float:
    """handeye.json's measured depth offset (mm), which the setting ``key`` asks for; an error naming the file
    and the key where it has none."""
    off = read_depth_offset(path)
    if off is None:
        raise ArtifactError(f"{path}: no measured depth offset (no board showed enough depth, or the calibration "
                            f"predates it: rerun calibrate), which {key}=true takes out of the depth")
    return off


def write_report(path: str | Path, report: pd.DataFrame) -> Path:
    return write_csv(path, report)


def read_report(path: str | Path) -> pd.DataFrame:
    return check_table(read_csv(path), REPORT, path)


def read_detections(path: str | Path) -> pd.DataFrame:
    """detections.csv, checked; ``reason`` "" where the frame was used."""
    df = check_table(read_csv(path), DETECTIONS, path)
    return df.assign(reason=df["reason"].fillna(""))


def write_detections(path: str | Path, detections: pd.DataFrame) -> Path:
    return write_csv(path, detections)
