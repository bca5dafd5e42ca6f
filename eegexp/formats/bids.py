"""BIDS EEG electrode positions: ``electrodes.tsv`` (name, x, y, z, type, material, and any extra columns,
described in its ``electrodes.json``) and ``coordsystem.json`` (units, the frame described, how the
positions were found, the anatomical landmarks where known). :func:`bids_stem` makes the entity-named
file stem, :func:`bids_folder` the ``sub-<label>/[ses-<label>/]eeg`` folder it belongs in."""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from ..core.errors import ConfigError
from ..core.io import atomic_write_text, write_json


@dataclass(frozen=True)
class Extra:
    """An extra column of electrodes.tsv: values, and how its sidecar describes them."""

    values: np.ndarray
    description: str
    units: str = ""


def bids_label(value: str, key: str) -> str:
    """A BIDS label: letters and digits only. Anything else is an error naming ``key``."""
    if not re.fullmatch(r"[A-Za-z0-9]+", str(value)):
        raise ConfigError(f"{key}: {value!r} is not a BIDS label (letters and digits only)")
    return str(value)


def bids_stem(subject: str, session: str | None, space: str) -> str:
    """``sub-<label>[_ses-<label>]_space-<label>``."""
    return f"sub-{subject}" + (f"_ses-{session}" if session else "") + f"_space-{space}"


def bids_folder(root: Path, subject: str, session: str | None) -> Path:
    return Path(root) / f"sub-{subject}" / (f"ses-{session}" if session else "") / "eeg"


def write_bids(tsv_path: Path, coordsystem_path: Path, names: list[str], xyz: np.ndarray, frame_name: str, description: str,
               fid: dict | None, extra: dict[str, Extra] | None = None, processing: str | None = None) -> list[Path]:
    """electrodes.tsv (+ its .json where there are ``extra`` columns) and coordsystem.json; ``frame_name``
    head (CapTrak) or anything else (Other). Written: the files, in that order."""
    tsv = pd.DataFrame({"name": names, "x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2], "type": "cup",
                        "material": "n/a"})
    for col, e in (extra or {}).items():
        tsv[col] = e.values
    made = [atomic_write_text(tsv_path, tsv.to_csv(sep="\t", index=False, float_format="%.3f", na_rep="n/a"))]
    if extra:
        side = {col: {"Description": e.description, **({"Units": e.units} if e.units else {})}
                for col, e in extra.items()}
        made.append(write_json(Path(tsv_path).with_suffix(".json"), side))
    coord = {"EEGCoordinateSystem": "CapTrak" if frame_name == "head" else "Other",
             "EEGCoordinateUnits": "mm", "EEGCoordinateSystemDescription": description}
    if processing:
        coord["EEGCoordinateProcessingDescription"] = processing
    if fid is not None:
        coord.update({"AnatomicalLandmarkCoordinates": {k: [round(float(c), 3) for c in v] for k, v in fid.items()},
                      "AnatomicalLandmarkCoordinateSystem": coord["EEGCoordinateSystem"],
                      "AnatomicalLandmarkCoordinateUnits": "mm"})
    made.append(write_json(coordsystem_path, coord))
    return made
