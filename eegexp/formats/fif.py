"""MNE digitization montages (``-dig.fif``), read by ``mne.channels.read_dig_fif``; metres on disk."""

from __future__ import annotations

import tempfile
from pathlib import Path

import mne
import numpy as np


def write_dig(path: Path, names: list[str], xyz: np.ndarray, fid: dict | None, head: bool) -> Path:
    kw = {k.lower() if k != "NAS" else "nasion": v / 1000.0 for k, v in (fid or {}).items()}
    montage = mne.channels.make_dig_montage(ch_pos={n: p / 1000.0 for n, p in zip(names, xyz)},
                                            coord_frame="head" if head else "unknown", **kw)
    with tempfile.TemporaryDirectory(dir=path.parent) as tmp:  # MNE writes in place: write aside, then rename
        tmp_path = Path(tmp) / path.name
        montage.save(tmp_path, overwrite=True, verbose=False)
        tmp_path.replace(path)
    return path
