"""The training data (``dataset/{split}/``, a split of ``dataset.splits``): cropped frames and targets
as ``.npy`` arrays that training memory-maps, and their ``meta.json`` (written last: its presence
means complete)."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Annotated, Optional

import numpy as np
from annotated_types import Len
from pydantic import Field, NonNegativeInt, PositiveFloat, PositiveInt

from ..core.errors import ArtifactError
from ..core.io import atomic_write_bytes, read_json, write_json
from .jsonfiles import Strict, validate_json
from .layout import DATASET_ARRAYS, DatasetDir
from .spec import FileSpec, Key

ARRAYS = FileSpec(
    "dataset/{split}/{rgb,depth,targets_2d,targets_3d,visible}.npy",
    "F frames of N electrodes (a split of dataset.splits: its sessions' frames, by session name), in "
    "`meta.json`'s order: `rgb` (F, h, w, 3) uint8 registered color; `depth` "
    "(F, h, w) uint16 mm; `targets_2d` (F, N, 2) float, pixels inside the unscaled crop (of the train "
    "split's camera: `camera_transfer` in meta.json); `targets_3d` "
    "(F, N, 3) float, mm in K; `visible` (F, N) bool.",
    writer="dataset",
)
META = FileSpec(
    "dataset/{split}/meta.json",
    "What the arrays hold.",
    keys=(
        Key("session", "str", "the capture session; the split's name where the rows come from several"),
        Key("frames", "list[int]", "frame number of each array row"),
        Key("sessions", "list[str]", "the capture session of each array row, where there are several",
            required=False),
        Key("electrodes", "list[str]", "electrode of each target row"),
        Key("crop_box", "object", "u0, v0, width, height (px in K): the window, fixed by the train labels"),
        Key("scale", "float", "input size relative to the train split's crop"),
        Key("input_size", "[h, w]", "the arrays' image size (px)"),
        Key("depth_camera", "object", "the intrinsics of the session's depth camera K (width, height, fx, fy, cx, "
            "cy, dist)", required=False),
        Key("camera_transfer", "object", "where the session's camera is not the train split's: `from` (that "
            "camera's intrinsics), `scale` [sx, sy] (px of this camera per px of that one) and `origin` [u, v] "
            "(the crop's exact corner): targets_2d are that camera's px inside its crop, "
            "image px = origin + targets_2d * scale", required=False),
        Key("units", "object", "of targets_2d, targets_3d, depth"),
    ),
    writer="dataset",
)

SPECS = (ARRAYS, META)


class CropBox(Strict):
    u0: NonNegativeInt
    v0: NonNegativeInt
    width: PositiveInt
    height: PositiveInt


class CameraTransfer(Strict):
    from_: dict = Field(alias="from")
    scale: Annotated[list[PositiveFloat], Len(2, 2)]
    origin: Annotated[list[float], Len(2, 2)]


class MetaFile(Strict):
    session: str
    frames: list[int]
    sessions: Optional[list[str]] = None
    electrodes: list[str]
    crop_box: CropBox
    scale: PositiveFloat
    input_size: Annotated[list[PositiveInt], Len(2, 2)]
    depth_camera: Optional[dict] = None
    camera_transfer: Optional[CameraTransfer] = None


def _check_arrays(d: DatasetDir, meta: MetaFile, arrays: dict[str, np.ndarray]) -> None:
    """The arrays must hold what meta.json says: one row per frame, one target per electrode, the input size."""
    F, N, (h, w) = len(meta.frames), len(meta.electrodes), meta.input_size
    if meta.sessions is not None and len(meta.sessions) != F:
        raise ArtifactError(f"{d.meta}: {len(meta.sessions)} sessions for {F} frames (one per array row)")
    want = {"rgb": (F, h, w, 3), "depth": (F, h, w), "targets_2d": (F, N, 2), "targets_3d": (F, N, 3), "visible": (F, N)}
    for name, shape in want.items():
        if arrays[name].shape != shape:
            raise ArtifactError(f"{d.array(name)}: shape {arrays[name].shape}, but {d.meta} says {shape} ({F} frames, "
                                f"{N} electrodes, input {h}x{w})")


def _save_npy(path: Path, arr: np.ndarray) -> None:
    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(arr))
    atomic_write_bytes(path, buf.getvalue())


def write_dataset(folder: str | Path, arrays: dict[str, np.ndarray], meta: dict) -> Path:
    """The arrays, then ``meta.json`` last."""
    d = DatasetDir(Path(folder))
    d.path.mkdir(parents=True, exist_ok=True)
    META.require_keys(meta, d.meta, "the dataset meta")
    for name in DATASET_ARRAYS:
        _save_npy(d.array(name), arrays[name])
    return write_json(d.meta, meta)


def read_dataset(folder: str | Path) -> dict:
    """The arrays of a dataset folder, memory-mapped, and its meta."""
    d = DatasetDir(Path(folder))
    if not d.meta.exists():
        raise ArtifactError(f"{d.meta}: not found (run the dataset stage)")
    raw = read_json(d.meta)
    meta = validate_json(raw, MetaFile, d.meta)
    out = {"meta": raw}
    for name in DATASET_ARRAYS:
        try:
            out[name] = np.load(d.array(name), mmap_mode="r")
        except (FileNotFoundError, ValueError) as e:
            raise ArtifactError(f"{d.array(name)}: unreadable ({e})") from None
    _check_arrays(d, meta, out)
    return out


def row_sessions(meta: dict) -> list[str]:
    """The capture session of each row of a dataset (one session's, or a split's of several)."""
    return list(meta["sessions"]) if meta.get("sessions") is not None else [meta["session"]] * len(meta["frames"])


def crop_box_of(meta: dict) -> tuple[int, int, int, int]:
    """``(u0, v0, width, height)`` of a dataset meta (or a model's ``crop_box``)."""
    b = meta["crop_box"] if "crop_box" in meta else meta
    return b["u0"], b["v0"], b["width"], b["height"]
