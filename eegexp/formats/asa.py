"""ASA electrode files (``.elc``, mm), read by ``mne.channels.read_custom_montage``."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..core.io import atomic_write_text


def write_elc(path: Path, names: list[str], xyz: np.ndarray) -> Path:
    lines = ["# ASA electrode file (eegexp)", "ReferenceLabel\tavg", "UnitPosition\tmm", f"NumberPositions=\t{len(names)}",
             "Positions", *(f"{p[0]:.3f}\t{p[1]:.3f}\t{p[2]:.3f}" for p in xyz), "Labels", *names]
    return atomic_write_text(path, "\n".join(lines) + "\n")
