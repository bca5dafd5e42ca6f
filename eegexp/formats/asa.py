"""ASA electrode files (``.elc``, mm) and BESA/EEGLAB ``.sfp`` files (label x y z, mm), both read by
``mne.channels.read_custom_montage``. The fiducials go where each format's readers look for them: ``.elc``
labels Nz, LPA, RPA; ``.sfp`` labels FidNz, FidT9, FidT10."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..core.io import atomic_write_text

ELC_FIDUCIALS = {"NAS": "Nz", "LPA": "LPA", "RPA": "RPA"}
SFP_FIDUCIALS = {"NAS": "FidNz", "LPA": "FidT9", "RPA": "FidT10"}


def _with_fiducials(names: list[str], xyz: np.ndarray, fid: dict | None, labels: dict) -> tuple[list[str], np.ndarray]:
    if not fid:
        return list(names), np.asarray(xyz, dtype=float)
    return [labels[k] for k in fid] + list(names), np.vstack([np.asarray(list(fid.values()), dtype=float), xyz])


def write_elc(path: Path, names: list[str], xyz: np.ndarray, fid: dict | None = None) -> Path:
    names, xyz = _with_fiducials(names, xyz, fid, ELC_FIDUCIALS)
    lines = ["# ASA electrode file (eegexp)", "ReferenceLabel\tavg", "UnitPosition\tmm", f"NumberPositions=\t{len(names)}",
             "Positions", *(f"{p[0]:.3f}\t{p[1]:.3f}\t{p[2]:.3f}" for p in xyz), "Labels", *names]
    return atomic_write_text(path, "\n".join(lines) + "\n")


def write_sfp(path: Path, names: list[str], xyz: np.ndarray, fid: dict | None = None) -> Path:
    names, xyz = _with_fiducials(names, xyz, fid, SFP_FIDUCIALS)
    return atomic_write_text(path, "".join(f"{n}\t{p[0]:.3f}\t{p[1]:.3f}\t{p[2]:.3f}\n" for n, p in zip(names, xyz)))
