"""BIDS EEG electrode positions: ``electrodes.tsv`` (name, x, y, z, type, material) and
``coordsystem.json`` (units, the frame described, the anatomical landmarks where known)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ..core.io import atomic_write_text, write_json


def write_bids(tsv_path: Path, coordsystem_path: Path, names: list[str], xyz: np.ndarray, frame_name: str, description: str,
               fid: dict | None) -> list[Path]:
    tsv = pd.DataFrame({"name": names, "x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2], "type": "cup",
                        "material": "n/a"})
    atomic_write_text(tsv_path, tsv.to_csv(sep="\t", index=False, float_format="%.3f", na_rep="n/a"))
    coord = {"EEGCoordinateSystem": "CapTrak" if frame_name == "head" else "Other",
             "EEGCoordinateUnits": "mm", "EEGCoordinateSystemDescription": description}
    if fid is not None:
        coord.update({"AnatomicalLandmarkCoordinates": {k: [round(float(c), 3) for c in v] for k, v in fid.items()},
                      "AnatomicalLandmarkCoordinateSystem": coord["EEGCoordinateSystem"],
                      "AnatomicalLandmarkCoordinateUnits": "mm"})
    write_json(coordsystem_path, coord)
    return [Path(tsv_path), Path(coordsystem_path)]
