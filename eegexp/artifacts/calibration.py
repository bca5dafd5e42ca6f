"""The calibration's artifacts (``calibration/``): the hand-eye result and its reports."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from .. import geometry as geo
from ..errors import ArtifactError
from ..io import read_csv, read_json, write_csv, write_json
from .spec import Column, FileSpec, Key, pose_columns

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
        Column("reprojection_px", "float", "px", "PnP reprojection RMS (empty: not found)"),
        Column("reason", "str", "", "why the frame was dropped (empty: used)"),
        *pose_columns("K_", "K", "CB"),
        *pose_columns(),
        Column("use", "str", "", "solve, eval or dropped"),
    ),
    writer="calibrate",
)

SPECS = (HANDEYE, REPORT, DETECTIONS)


def write_handeye(path: str | Path, handeye: dict) -> Path:
    missing = [k for k in HANDEYE.required_keys if k not in handeye]
    if missing:
        raise ArtifactError(f"{path}: the calibration lacks {missing}")
    return write_json(path, handeye)


def read_handeye(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """``(T_R_K, T_EF_CB)`` from a handeye.json, checked to be rigid transforms."""
    d = read_json(path)
    try:
        return (geo.check_transform(np.array(d["T_R_K"]), f"{path}: T_R_K"),
                geo.check_transform(np.array(d["T_EF_CB"]), f"{path}: T_EF_CB"))
    except KeyError as e:
        raise ArtifactError(f"{path}: missing key {e}") from None


def write_report(path: str | Path, report: pd.DataFrame) -> Path:
    return write_csv(path, report)


def read_report(path: str | Path) -> pd.DataFrame:
    return read_csv(path, REPORT.column_names)


def write_detections(path: str | Path, detections: pd.DataFrame) -> Path:
    return write_csv(path, detections)
