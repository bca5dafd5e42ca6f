"""The training data (``dataset/{session}/``): cropped frames and targets as ``.npy`` arrays that
training memory-maps, and their ``meta.json`` (written last: its presence means complete)."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np

from ..errors import ArtifactError
from ..io import atomic_write_bytes, write_json
from .layout import DATASET_ARRAYS, DatasetDir
from .spec import FileSpec, Key

ARRAYS = FileSpec(
    "dataset/{session}/{rgb,depth,targets_2d,targets_3d,visible}.npy",
    "F frames of N electrodes, in `meta.json`'s order: `rgb` (F, h, w, 3) uint8 registered color; `depth` "
    "(F, h, w) uint16 mm; `targets_2d` (F, N, 2) float, pixels inside the unscaled crop; `targets_3d` "
    "(F, N, 3) float, mm in K; `visible` (F, N) bool.",
    writer="dataset",
)
META = FileSpec(
    "dataset/{session}/meta.json",
    "What the arrays hold.",
    keys=(
        Key("session", "str", "the capture session"),
        Key("frames", "list[int]", "frame number of each array row"),
        Key("electrodes", "list[str]", "electrode of each target row"),
        Key("crop_box", "object", "u0, v0, width, height (px in K): the window, fixed by the train labels"),
        Key("scale", "float", "input size relative to the crop"),
        Key("input_size", "[h, w]", "the arrays' image size (px)"),
        Key("units", "object", "of targets_2d, targets_3d, depth"),
    ),
    writer="dataset",
)

SPECS = (ARRAYS, META)


def _save_npy(path: Path, arr: np.ndarray) -> None:
    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(arr))
    atomic_write_bytes(path, buf.getvalue())


def write_dataset(folder: str | Path, arrays: dict[str, np.ndarray], meta: dict) -> Path:
    """The arrays, then ``meta.json`` last."""
    d = DatasetDir(Path(folder))
    d.path.mkdir(parents=True, exist_ok=True)
    missing = [k for k in META.required_keys if k not in meta]
    if missing:
        raise ArtifactError(f"{d.meta}: the dataset meta lacks {missing}")
    for name in DATASET_ARRAYS:
        _save_npy(d.array(name), arrays[name])
    return write_json(d.meta, meta)


def read_dataset(folder: str | Path) -> dict:
    """The arrays of a dataset folder, memory-mapped, and its meta."""
    d = DatasetDir(Path(folder))
    if not d.meta.exists():
        raise ArtifactError(f"{d.meta}: not found (run the dataset stage)")
    out = {"meta": json.loads(d.meta.read_text())}
    for name in DATASET_ARRAYS:
        try:
            out[name] = np.load(d.array(name), mmap_mode="r")
        except (FileNotFoundError, ValueError) as e:
            raise ArtifactError(f"{d.array(name)}: unreadable ({e})") from None
    return out


def crop_box_of(meta: dict) -> tuple[int, int, int, int]:
    """``(u0, v0, width, height)`` of a dataset meta (or a model's ``crop_box``)."""
    b = meta["crop_box"] if "crop_box" in meta else meta
    return b["u0"], b["v0"], b["width"], b["height"]
