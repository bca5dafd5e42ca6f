"""A subject's montage (``localize/{session}/``): the electrodes fused over a session's frames, in the head
frame, with their uncertainty; each frame's registration and views; the files EEG software loads; and, on
the simulator, how far the montage is from the truth."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from ..core.io import write_csv, write_json
from .spec import Column, FileSpec, Key, pose_columns

RECORDING = FileSpec(
    "(localize.input) camera.json, frames/{frame:06d}_{color,depth}.png[, frames.csv]",
    "What localize reads: a capture session of the rig, or a recording of any RGB-D camera in the same form "
    "without frames.csv (its frames: those with both PNGs, by number; no robot pose needed).",
    writer="capture, or the camera's own recorder",
)
MONTAGE = FileSpec(
    "localize/{session}/montage.csv",
    "One row per electrode and fiducial of the subject's montage, in the montage's frame (montage.json's "
    "`frame`: head, or K of the reference frame where there are no fiducials).",
    columns=(
        Column("name", "str", "", "electrode name (eeg_cap.electrodes), or NAS, LPA, RPA"),
        Column("kind", "str", "", "electrode or fiducial"),
        Column("x", "float", "mm", "position x"), Column("y", "float", "mm", "position y"),
        Column("z", "float", "mm", "position z"),
        Column("n_views", "int", "", "the frames whose view of it the fusion kept (0: given, not fused)"),
        Column("n_rejected", "int", "", "views rejected as outliers"),
        Column("spread_mm", "float", "mm", "the kept views' RMS distance from the fused position", nullable=True),
        Column("ci95_mm", "float", "mm", "radius of the 95 % confidence ball of the fused position (independent, "
               "isotropic views: a lower bound)", nullable=True),
    ),
    writer="localize",
    unique=("name",),
)
REGISTRATION = FileSpec(
    "localize/{session}/registration.csv",
    "One row per frame: its pose in the model frame M (K of the reference frame) and how it was found.",
    columns=(
        Column("frame", "int", "", "frame number"),
        Column("accepted", "bool", "", "registered: its views enter the fusion"),
        Column("reason", "str", "", "why not: no_seed, no_depth, fitness, coverage, rmse or correction", nullable=True),
        Column("fitness", "float", "", "share of the frame's cropped points matched", nullable=True),
        Column("rmse_mm", "float", "mm", "inlier RMSE", nullable=True),
        *pose_columns("", "M", "K"),
    ),
    writer="localize",
    unique=("frame",),
    notes=("The pose columns are empty for a frame without a seed.",),
)
VIEWS = FileSpec(
    "localize/{session}/views.csv",
    "Every view the fusion had: one row per registered frame and point it saw, in the model frame M.",
    columns=(
        Column("frame", "int", "", "frame number"),
        Column("name", "str", "", "electrode or fiducial"),
        Column("x", "float", "mm", "in M"), Column("y", "float", "mm", "in M"), Column("z", "float", "mm", "in M"),
        Column("kept", "bool", "", "an inlier of the fusion"),
    ),
    writer="localize",
)
SUMMARY = FileSpec(
    "localize/{session}/montage.json",
    "What the montage is and how it was made; written last.",
    keys=(
        Key("subject", "str", "the BIDS subject label"),
        Key("bids_session", "str | null", "the BIDS session label"),
        Key("frame", "str", "head (CapTrak) or K (the reference frame's depth camera)"),
        Key("description", "str", "how the positions were found, as the files say it"),
        Key("source", "str", "network (a trained run's predictions) or labels (the generated labels: the floor "
            "the fusion and registration allow)"),
        Key("model", "str | null", "the model.pt, where the network predicted"),
        Key("registration", "str", "images, flange or truth"),
        Key("reference_frame", "int", "the frame whose K is the model frame M"),
        Key("frames", "int", "frames of the session"),
        Key("registered", "int", "frames registered"),
        Key("fiducials_from", "str", "predicted by the network and fused, marked on one frame, or empty (none)"),
        Key("T_frame_M", "4x4 list", "the model frame M into the montage's frame"),
        Key("files", "list", "the files written for EEG software (relative to this folder)"),
        Key("seconds", "object", "wall time of predict, register, fuse", required=False),
        Key("runtime", "str", "what ran the network (localize.runtime; auto's choice)", required=False),
        Key("runtime_reason", "str", "why that runtime: auto's measurement, or asked for", required=False),
        Key("fiducial_correction", "object", "a network's fiducials corrected by their error on the held-out frames "
            "of its training dataset (3D: the median; 2D: what its pixels' rays aim off by): frames, dataset, offsets_mm "
            "and spread_mm of NAS, LPA, RPA (in the frame of the first frame's labelled electrodes)", required=False),
    ),
    writer="localize",
)
ACCURACY = FileSpec(
    "localize/{session}/accuracy.json",
    "Simulator only: the montage against the truth in the true head frame (from the truth's fiducials).",
    keys=(
        Key("electrodes", "object", "per-electrode Euclidean error (mm): mean, median, p95, max, and after a rigid "
            "alignment to the truth (rigid_*: the shape's error apart from the frame's)"),
        Key("per_electrode", "object", "name: error_mm, rigid_error_mm"),
        Key("fiducials", "object", "name: the fused (or given) fiducial's error in M (mm)", required=False),
        Key("head_frame", "object", "rotation_deg and offset_mm of the head frame from the true one",
            required=False),
        Key("fiducials_to_electrodes", "object", "name: the fiducial's error (mm) once the montage's electrodes are "
            "aligned rigidly to the truth in M: its error against the electrodes, which the head coordinates carry (a "
            "place of the whole montage in M, which the head frame cancels, apart)", required=False),
        Key("head_frame_to_electrodes", "object", "rotation_deg and offset_mm of the head frame from the true one "
            "after the same alignment", required=False),
        Key("one_frame", "object", "the same statistics for the reference frame's own predictions alone, in the "
            "true head frame (what export does with one frame)", required=False),
    ),
    writer="localize",
)
FILES = FileSpec(
    "localize/{session}/bids/sub-{subject}/[ses-{ses}/]eeg/*, montage.{elc,sfp}, montage-dig.fif, montage.{md,png}",
    "The files EEG software loads: BIDS `sub-<label>[_ses-<label>]_space-CapTrak_electrodes.tsv` (name, x, y, z, "
    "type, material, n_views, spread, ci95), its `_electrodes.json` (the extra columns described), "
    "`_coordsystem.json` (units mm, the landmarks, EEGCoordinateProcessingDescription); ASA `.elc` and BESA/EEGLAB "
    "`.sfp` (mm; fiducials as Nz/LPA/RPA and FidNz/FidT9/FidT10); an MNE `-dig.fif` (metres, head frame); a table "
    "(md) and a figure of the montage with its uncertainty.",
    writer="localize",
    notes=("Without fiducials the space is `Other` (K of the reference frame) and the coordsystem says so.",),
)
SPECS = (RECORDING, MONTAGE, REGISTRATION, VIEWS, SUMMARY, ACCURACY, FILES)


def write_montage_table(path: str | Path, df: pd.DataFrame) -> Path:
    return write_csv(path, df[MONTAGE.column_names])


def write_registration(path: str | Path, df: pd.DataFrame) -> Path:
    return write_csv(path, df[REGISTRATION.column_names])


def write_views(path: str | Path, df: pd.DataFrame) -> Path:
    return write_csv(path, df[VIEWS.column_names])


def write_summary(path: str | Path, record: dict) -> Path:
    SUMMARY.require_keys(record, path, "the montage summary")
    return write_json(path, record)


def write_accuracy(path: str | Path, record: dict) -> Path:
    return write_json(path, record)
