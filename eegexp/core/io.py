"""Artifact I/O. Every write is atomic (temp file in the same folder, fsync, rename), so an
interrupted run never leaves a file that looks complete."""

from __future__ import annotations

import json
import os
import re
import tempfile
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from .errors import DISK_FULL, ArtifactError, disk_full

_UMASK = os.umask(0)
os.umask(_UMASK)


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        # named for its writer: a killed writer's is found and removed by remove_stale_temporaries
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.{os.getpid()}.", suffix=".tmp", dir=path.parent)
    except OSError as e:
        if e.errno in DISK_FULL:
            raise disk_full(path.parent, path.name, len(data)) from None
        raise
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes 0600; artifacts are ordinary files
        os.replace(tmp, path)
    except BaseException as e:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        if isinstance(e, OSError) and e.errno in DISK_FULL:  # the temporary file is gone: nothing half-written
            raise disk_full(path.parent, path.name, len(data)) from None
        raise
    return path


def atomic_link(src: str | Path, path: str | Path) -> Path:
    """``path`` becomes a hard link to ``src`` (the same bytes, no second copy on disk), atomically; a
    copy where the file system has no hard links. ``src`` must itself only ever be replaced by
    :func:`atomic_write_bytes` (a new file, never rewritten in place), or both would change."""
    src, path = Path(src), Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.link.tmp")
    try:
        tmp.unlink(missing_ok=True)
        os.link(src, tmp)
    except OSError:
        return atomic_write_bytes(path, src.read_bytes())
    try:
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


_TEMPORARY = re.compile(r"\.(?P<name>.+)\.(?P<pid>[0-9]+)\.(?:[a-z0-9_]{8}|link)\.tmp")  # ours, and no one else's


def remove_stale_temporaries(folder: str | Path) -> list[Path]:
    """Remove the temporary files in ``folder`` and its subfolders (one level: a capture's frames/) that an
    atomic write of a process no longer running left (a writer killed outright, SIGKILL or a power cut,
    between creating and renaming it): they are never an artifact, only disk. A live writer's are kept, and
    only files named as :func:`atomic_write_bytes` and :func:`atomic_link` name them are looked at.
    Returns those removed."""
    folder = Path(folder)
    removed = []
    for p in [*folder.glob(".*.tmp"), *folder.glob("*/.*.tmp")]:
        m = _TEMPORARY.fullmatch(p.name)
        if m is None:
            continue
        try:
            os.kill(int(m["pid"]), 0)
            continue  # its writer still runs
        except ProcessLookupError:
            pass
        except PermissionError:
            continue  # another user's live process
        except OverflowError:
            continue
        p.unlink(missing_ok=True)
        removed.append(p)
    return removed


def atomic_write_text(path: str | Path, text: str) -> Path:
    return atomic_write_bytes(path, text.encode())


def write_json(path: str | Path, obj) -> Path:
    return atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=False) + "\n")


def read_json(path: str | Path) -> dict:
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise ArtifactError(f"{path}: not found") from None
    except json.JSONDecodeError as e:
        raise ArtifactError(f"{path}: not valid JSON ({e})") from None


def write_csv(path: str | Path, df: pd.DataFrame) -> Path:
    return atomic_write_text(path, df.to_csv(index=False, lineterminator="\n"))


def read_csv(path: str | Path, columns: list[str] | None = None) -> pd.DataFrame:
    path = Path(path)
    try:
        df = pd.read_csv(path)
    except FileNotFoundError:
        raise ArtifactError(f"{path}: not found") from None
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as e:
        raise ArtifactError(f"{path}: not a readable CSV ({e})") from None
    if columns:
        missing = [c for c in columns if c not in df.columns]
        if missing:
            raise ArtifactError(f"{path}: missing column(s) {missing}")
    return df


def write_png(path: str | Path, image: np.ndarray, compression: int = 1) -> Path:
    """Write an 8-bit RGB (H, W, 3) or 16-bit single-channel (H, W) image as PNG, atomically."""
    img = np.asarray(image)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
    ok, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, int(compression)])
    if not ok:
        raise ArtifactError(f"{path}: PNG encoding failed")
    return atomic_write_bytes(path, buf.tobytes())


def read_png(path: str | Path, color: bool, shape: tuple[int, int] | None = None) -> np.ndarray:
    """Read a color PNG as RGB uint8 (``color=True``) or a depth PNG as uint16 mm, checked: a colour image
    8-bit with three channels, a depth image 16-bit with one, and (``shape``: height, width, its camera's)
    of its camera's size. Anything else is one line naming the file."""
    path = Path(path)
    if not path.is_file():
        raise ArtifactError(f"{path}: image not found")
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ArtifactError(f"{path}: not a readable image (truncated or not a PNG)")
    if color:
        if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
            raise ArtifactError(f"{path}: a colour image must be 8-bit with 3 channels, got {_kind(img)}")
    elif img.dtype != np.uint16 or img.ndim != 2:
        raise ArtifactError(f"{path}: a depth image must be 16-bit (mm) with 1 channel, got {_kind(img)}")
    if shape is not None and img.shape[:2] != tuple(shape):
        raise ArtifactError(f"{path}: {img.shape[1]} x {img.shape[0]} px, but its camera in camera.json is "
                            f"{shape[1]} x {shape[0]} px")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB) if color else img


def _kind(img: np.ndarray) -> str:
    channels = 1 if img.ndim == 2 else img.shape[2]
    return f"{8 * img.dtype.itemsize}-bit with {channels} channel{'s' if channels > 1 else ''}"
