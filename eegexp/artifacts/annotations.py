"""The annotations (``annotations/``): the reference frame marked once, and the manual labels.

Written by the simulated annotators (annotate, manual stages) or by a person with the
annotation tool, exactly alike; read by labels, label quality, evaluate and export.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import ArtifactError
from ..io import read_csv, read_json, write_csv, write_json
from .spec import Column, FileSpec, Key

FIDUCIALS = ("NAS", "LPA", "RPA")  # nasion, left and right preauricular points: MNE's head frame

POINT = (
    Column("frame", "int", "", "frame number of the session"),
    Column("electrode", "str", "", "electrode name (eeg_cap.electrodes)"),
    Column("u", "float", "px", "column in the registered image (the depth camera K's pixels)"),
    Column("v", "float", "px", "row"),
    Column("x", "float", "mm", "3D point in K through the depth (empty: no depth near the click)"),
    Column("y", "float", "mm", "3D point in K"),
    Column("z", "float", "mm", "3D point in K"),
)
POINT_COLUMNS = [c.name for c in POINT]  # manual.csv and predict's CSV: the same table

REFERENCE = FileSpec(
    "annotations/reference.json",
    "The electrodes marked once, in one frame of the train session; eq. (1) carries them to the flange.",
    keys=(
        Key("session", "str", "the annotated session (train)"),
        Key("frame", "int", "the annotated frame"),
        Key("annotator", "str", "who clicked: simulated (noise) or the annotation tool"),
        Key("units", "str", "px for u, v in the registered image; mm for x, y, z in K"),
        Key("orientation", "str", "\"identity\": electrode orientations as in the paper"),
        Key("electrodes", "list", "one entry per electrode of the cap: name, u, v (px), x, y, z (mm, K), "
            "normal (unit, K), depth_search_px (distance of the depth used)"),
        Key("fiducials", "list", "optional NAS, LPA, RPA: name, u, v, x, y, z, source (define the head frame)",
            required=False),
    ),
    writer="annotate",
)
ELECTRODE_KEYS = ("name", "u", "v", "x", "y", "z")

MANUAL = FileSpec(
    "annotations/manual.csv",
    "Manual labels of the test frames: one row per clearly visible electrode and frame.",
    columns=POINT,
    writer="manual",
)

PROGRESS = FileSpec(
    "annotations/{reference.json,manual.csv}.progress.json",
    "The annotation tool's state (every click, skip and frame), so a closed browser or stopped server "
    "loses nothing.",
    keys=(Key("mode", "str", "manual or reference"), Key("session", "str", "the annotated session"),
          Key("electrodes", "list", "names in order (fiducials last in the reference mode)"),
          Key("marks", "object", "frame -> the ordered actions: {electrode, u, v, x, y, z} or {electrode, skipped}")),
    writer="annotate-ui",
)

SPECS = (REFERENCE, MANUAL, PROGRESS)


def write_reference(path: str | Path, reference: dict) -> Path:
    missing = [k for k in REFERENCE.required_keys if k not in reference]
    if missing:
        raise ArtifactError(f"{path}: the reference annotation lacks {missing}")
    return write_json(path, reference)


def read_reference_json(path: str | Path) -> dict:
    """The reference annotation as written (a mapping), with its electrodes checked for their keys."""
    d = read_json(path)
    for e in d.get("electrodes", []):
        missing = [k for k in ELECTRODE_KEYS if k not in e]
        if missing:
            raise ArtifactError(f"{path}: electrode {e.get('name')!r} lacks {missing}")
    return d


def read_reference(path: str | Path) -> dict:
    """The reference annotation: frame, electrode names, positions (N, 3) and normals (N, 3) in K."""
    d = read_json(path)
    try:
        els = d["electrodes"]
        return {
            "frame": int(d["frame"]),
            "names": [e["name"] for e in els],
            "points_K": np.array([[e["x"], e["y"], e["z"]] for e in els], dtype=float),
            "normals_K": np.array([e.get("normal", [np.nan] * 3) for e in els], dtype=float),
        }
    except (KeyError, TypeError, ValueError) as e:
        raise ArtifactError(f"{path}: malformed reference annotation ({e!r})") from None


def fiducials_of(reference: dict) -> dict[str, np.ndarray] | None:
    """NAS, LPA, RPA (K, mm) of a reference annotation mapping, or None where any is missing."""
    fid = {f["name"]: np.array([f["x"], f["y"], f["z"]], float) for f in reference.get("fiducials", [])}
    return {n: fid[n] for n in FIDUCIALS} if set(FIDUCIALS) <= set(fid) else None


def write_points(path: str | Path, points: pd.DataFrame) -> Path:
    """manual.csv or predict's CSV (frame, electrode, u, v, x, y, z)."""
    return write_csv(path, points[POINT_COLUMNS])


def read_manual(path: str | Path, columns: list[str] | None = None) -> pd.DataFrame:
    return read_csv(path, POINT_COLUMNS if columns is None else columns)


def read_progress(path: str | Path) -> dict:
    """The annotation tool's progress file (:data:`PROGRESS`)."""
    return read_json(path)


def write_progress(path: str | Path, state: dict) -> Path:
    return write_json(path, state)
