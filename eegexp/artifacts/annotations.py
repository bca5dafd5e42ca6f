"""The annotations (``annotations/``): the reference frame marked once, and the manual labels.

Written by the simulated annotators (annotate, manual stages) or by a person with the
annotation tool, exactly alike; read by labels, label quality, evaluate and export.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ..core.data import FIDUCIALS
from ..core.errors import ArtifactError
from ..core.io import read_csv, read_json, write_csv, write_json
from .jsonfiles import Finite, Strict, fixed, read_model, validate_json
from .spec import Column, FileSpec, Key
from .tables import check_table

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
    "The electrodes marked once, in one frame of the train session (or each in a frame of its own, "
    "labels.reference_mode=per_electrode); eq. (1) carries them to the flange, each with its frame's pose. "
    "A session of another phantom (capture.sessions.<s>.reference_session = s, experiment=heads) has its own "
    "in `annotations/{session}/reference.json`, the same keys.",
    keys=(
        Key("session", "str", "the annotated session (train, or the phantom's own session)"),
        Key("frame", "int", "the annotated frame (per electrode: the reference frame, where the fiducials are "
            "and where the labels stage carries every electrode)"),
        Key("annotator", "str", "who clicked: simulated (noise) or the annotation tool"),
        Key("units", "str", "px for u, v in the registered image; mm for x, y, z in K"),
        Key("orientation", "str", "\"identity\": electrode orientations as in the paper"),
        Key("electrodes", "list", "one entry per electrode of the cap: name, u, v (px), x, y, z (mm, K), "
            "normal (unit, K), depth_search_px (distance of the depth used), and frame where it was marked in "
            "another frame than the file's (x, y, z, normal then in K of that frame)"),
        Key("fiducials", "list", "optional NAS, LPA, RPA: name, u, v, x, y, z, source (define the head frame)",
            required=False),
        Key("fiducial_views", "list", "optional: the fiducials marked again in other frames, each where it is seen: "
            "name, frame, u, v, x, y, z (K of that frame), source; the phantom stage carries each into the model "
            "frame by its frame's registration and takes each fiducial's median with its mark in `fiducials`",
            required=False),
    ),
    writer="annotate",
)

MANUAL = FileSpec(
    "annotations/manual.csv",
    "Manual labels of the test frames: one row per clearly visible electrode and frame.",
    columns=tuple(c if c.name not in "xyz" else Column(c.name, c.dtype, c.unit, c.doc, nullable=True) for c in POINT),
    writer="manual",
    unique=("frame", "electrode"),
)

FIDUCIAL_MARKS = FileSpec(
    "annotations/{session}/fiducials.json",
    "The nasion and the left and right preauricular points marked in a session (the annotation tool's "
    "fiducials mode), each in a frame where it is seen: what gives a montage its head frame "
    "(localize.fiducials_file) where the points have no fiducials. The train session's is "
    "`annotations/fiducials.json`.",
    keys=(
        Key("session", "str", "the annotated session"),
        Key("frame", "int", "the frame the nasion was marked in"),
        Key("annotator", "str", "who clicked"),
        Key("units", "str", "px for u, v in the registered image; mm for x, y, z in K"),
        Key("fiducials", "list", "NAS, LPA, RPA: name, u, v (px), x, y, z (mm, K of its frame), frame, source; "
            "one marked in several frames (once in each) is in it as often, and the montage takes their median"),
    ),
    writer="annotate-ui",
)

PROGRESS = FileSpec(
    "annotations/{reference.json,manual.csv,fiducials.json}.progress.json",
    "The annotation tool's state (every click, skip and frame), so a closed browser or stopped server "
    "loses nothing.",
    keys=(Key("mode", "str", "manual, reference or fiducials"), Key("session", "str", "the annotated session"),
          Key("electrodes", "list", "names in order (fiducials last in the reference mode)"),
          Key("marks", "object", "frame -> the ordered actions: {electrode, u, v, x, y, z} or {electrode, skipped}")),
    writer="annotate-ui",
)

SPECS = (REFERENCE, MANUAL, FIDUCIAL_MARKS, PROGRESS)


class Click(Strict):
    """An electrode (or fiducial) of reference.json: the click (px) and its 3D point in K (mm)."""

    name: str
    u: Finite
    v: Finite
    x: Finite
    y: Finite
    z: Finite
    normal: fixed(3) | None = None
    frame: int | None = None  # marked in this frame (a reference that spans frames); None: the file's


class ReferenceFile(Strict):
    session: str
    frame: int
    electrodes: list[Click]
    fiducials: list[Click] = []
    fiducial_views: list[Click] = []


class FiducialMarks(Strict):
    """What a head frame is made from: fiducials.json, or reference.json's fiducials (the same keys)."""

    session: str
    frame: int
    fiducials: list[Click] = []
    fiducial_views: list[Click] = []  # reference.json's: marked again in other frames


def write_fiducials(path: str | Path, marks: dict) -> Path:
    FIDUCIAL_MARKS.require_keys(marks, path, "the fiducials")
    return write_json(path, marks)


def read_fiducials_json(path: str | Path) -> dict:
    """fiducials.json as written (a mapping), checked: every click finite."""
    d = read_json(path)
    validate_json(d, FiducialMarks, path)
    return d


def read_fiducial_marks(path: str | Path) -> dict[str, list[tuple[int, np.ndarray]]]:
    """:func:`fiducial_marks` of the file at ``path``."""
    return fiducial_marks(read_json(path), path)


def fiducial_marks(data: dict, path: str | Path) -> dict[str, list[tuple[int, np.ndarray]]]:
    """NAS, LPA, RPA of fiducials.json or of a reference annotation (``data``, read from ``path``): name ->
    every mark of it, (the frame it was marked in, its point in K of that frame), in the file's order (a
    reference's ``fiducial_views`` after its ``fiducials``). Each of the three must be there; one may be marked in several frames, once in
    each."""
    marks = validate_json(data, FiducialMarks, path)
    clicks = [*marks.fiducials, *marks.fiducial_views]
    found = [f.name for f in clicks]
    missing, foreign = [n for n in FIDUCIALS if n not in found], [n for n in found if n not in FIDUCIALS]
    where = [(f.name, marks.frame if f.frame is None else f.frame) for f in clicks]
    dup = sorted({w for w in where if where.count(w) > 1})
    if missing or foreign or dup:
        raise ArtifactError(f"{path}: " + (f"{missing} not marked; a head frame needs {', '.join(FIDUCIALS)}" if missing
                            else f"fiducials {found}: only {', '.join(FIDUCIALS)} make a head frame" if foreign
                            else f"fiducial(s) {[n for n, _ in dup]} marked more than once in frame(s) "
                            f"{[fr for _, fr in dup]}"))
    out: dict[str, list[tuple[int, np.ndarray]]] = {n: [] for n in FIDUCIALS}
    for f, (_, fr) in zip(clicks, where):
        out[f.name].append((int(fr), np.array([f.x, f.y, f.z], dtype=float)))
    return out


def write_reference(path: str | Path, reference: dict) -> Path:
    REFERENCE.require_keys(reference, path, "the reference annotation")
    return write_json(path, reference)


def check_names(path: str | Path, found: list[str], names: list[str], what: str = "electrode(s)") -> None:
    """``found`` must be exactly the cap's electrodes ``names``, each once."""
    dup = sorted({n for n in found if found.count(n) > 1})
    missing = [n for n in names if n not in found]
    extra = [n for n in found if n not in names]
    if dup or missing or extra:
        problem = (f"{what} {missing} of eeg_cap.electrodes are not annotated" if missing else
                   f"{what} {extra} are not on the cap (eeg_cap.electrodes: {names})" if extra else
                   f"{what} {dup} are annotated more than once")
        raise ArtifactError(f"{path}: {problem}")


def read_reference_json(path: str | Path, names: list[str] | None = None) -> dict:
    """The reference annotation as written (a mapping), checked: every click finite, and with
    ``names`` exactly the cap's electrodes."""
    d = read_json(path)
    ref = validate_json(d, ReferenceFile, path)
    if names is not None:
        check_names(path, [e.name for e in ref.electrodes], list(names))
    return d


def read_reference(path: str | Path, names: list[str] | None = None) -> dict:
    """The reference annotation: frame, electrode names, positions (N, 3) and normals (N, 3) in K,
    in the cap's order where ``names`` is given (which the file must hold exactly), and ``frames`` (N,),
    the frame each was marked in (K of that frame; :func:`eegexp.labels.transfer.prepare_reference` carries
    them to the reference frame)."""
    ref = read_model(path, ReferenceFile)
    els = {e.name: e for e in ref.electrodes}
    order = [e.name for e in ref.electrodes]
    if names is not None:
        check_names(path, order, list(names))
        order = list(names)
    return {
        "frame": ref.frame,
        "names": order,
        "points_K": np.array([[els[n].x, els[n].y, els[n].z] for n in order], dtype=float),
        "normals_K": np.array([els[n].normal if els[n].normal is not None else [np.nan] * 3 for n in order],
                              dtype=float),
        "frames": np.array([ref.frame if els[n].frame is None else els[n].frame for n in order], dtype=int),
    }


def fiducials_of(reference: dict) -> dict[str, np.ndarray] | None:
    """NAS, LPA, RPA (K, mm) of a reference annotation mapping, or None where any is missing."""
    fid = {f["name"]: np.array([f["x"], f["y"], f["z"]], float) for f in reference.get("fiducials", [])}
    return {n: fid[n] for n in FIDUCIALS} if set(FIDUCIALS) <= set(fid) else None


def write_points(path: str | Path, points: pd.DataFrame) -> Path:
    """manual.csv or predict's CSV (frame, electrode, u, v, x, y, z)."""
    return write_csv(path, points[POINT_COLUMNS])


def read_manual(path: str | Path, columns: list[str] | None = None, names: list[str] | None = None) -> pd.DataFrame:
    """manual.csv (or predict's CSV), checked: pixels finite, 3D points finite or empty, one row per frame
    and electrode, and with ``names`` only the cap's electrodes."""
    spec = MANUAL if columns is None else MANUAL.subset(columns)
    return check_table(read_csv(path), spec, path, names)


def read_progress(path: str | Path) -> dict:
    """The annotation tool's progress file (:data:`PROGRESS`)."""
    return read_json(path)


def write_progress(path: str | Path, state: dict) -> Path:
    return write_json(path, state)
