"""The data side of learning (paper 2.3): the crop window, frames as the networks see them,
label tables to target arrays, the train/validation split and batches.

Pixels: ``u`` column, ``v`` row, in the depth camera K's (registered) image; a crop box is
``(u0, v0, width, height)`` in those pixels. 3D targets are mm in K.
"""

from __future__ import annotations

import logging

import cv2
import numpy as np
import pandas as pd
from tqdm import tqdm

from ..core.camera import RGBDCamera, register_color_to_depth
from ..core.data import FIDUCIALS, SessionFrames
from ..core.errors import ArtifactError, ConfigError

log = logging.getLogger("eegexp.dataset")

# what each input modality stacks, in channel order; the network's input channels follow
MODALITIES = {"rgb": ("rgb",), "d": ("depth",), "rgbd": ("rgb", "depth")}
PLANE_CHANNELS = {"rgb": 3, "depth": 1}


def in_chans(modality: str) -> int:
    """Input channels of a modality: 3 (rgb), 1 (d), 4 (rgbd)."""
    return sum(PLANE_CHANNELS[p] for p in MODALITIES[modality])


def to_crop(uv: np.ndarray, box: tuple[int, int, int, int]) -> np.ndarray:
    """Image pixels (..., 2) to pixels inside the crop ``box`` (u0, v0, width, height)."""
    return np.asarray(uv, dtype=float) - np.array(box[:2], dtype=float)


def from_crop(uv_crop: np.ndarray, box: tuple[int, int, int, int]) -> np.ndarray:
    """Pixels inside the crop (..., 2) back to image pixels."""
    return np.asarray(uv_crop, dtype=float) + np.array(box[:2], dtype=float)


def crop_box(train_labels: pd.DataFrame, margin_px: int, image_shape: tuple[int, int]) -> tuple[int, int, int, int]:
    """``(u0, v0, width, height)`` of the window: the training labels' pixel extent plus a margin,
    clipped to the image."""
    uv = train_labels[["u", "v"]].to_numpy(dtype=float)
    uv = uv[np.isfinite(uv).all(1)]
    if len(uv) == 0:
        raise ArtifactError("the training labels have no finite pixel coordinates: no crop can be fixed")
    H, W = image_shape
    u0 = max(int(np.floor(uv[:, 0].min())) - margin_px, 0)
    v0 = max(int(np.floor(uv[:, 1].min())) - margin_px, 0)
    u1 = min(int(np.ceil(uv[:, 0].max())) + margin_px + 1, W)
    v1 = min(int(np.ceil(uv[:, 1].max())) + margin_px + 1, H)
    return u0, v0, u1 - u0, v1 - v0


def label_arrays(labels: pd.DataFrame, names: list[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Frame ids (F,), pixels (F, N, 2), 3D points (F, N, 3) and visibility (F, N) from a labels table."""
    missing = sorted(set(names) - set(labels["electrode"]))
    if missing:
        raise ArtifactError(f"labels lack electrode(s) {missing}")
    frames = np.sort(labels["frame"].unique())
    wide = labels.set_index(["frame", "electrode"]).reindex(pd.MultiIndex.from_product([frames, names]))
    F, N = len(frames), len(names)
    return (frames, wide[["u", "v"]].to_numpy(float).reshape(F, N, 2), wide[["x", "y", "z"]].to_numpy(float).reshape(F, N, 3),
            wide["visible"].fillna(False).to_numpy(bool).reshape(F, N))


def crop_frame(color: np.ndarray, depth: np.ndarray, camera: RGBDCamera, box: tuple[int, int, int, int],
               size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """A frame as the networks see it: color registered into K, both cropped to ``box`` (u0, v0,
    w, h) and resized to ``size`` (h, w): area for color, nearest for depth (no mixing across holes)."""
    u0, v0, w, h = box
    reg = register_color_to_depth(color, depth, camera)
    c, dd = reg[v0 : v0 + h, u0 : u0 + w], depth[v0 : v0 + h, u0 : u0 + w]
    sh, sw = size
    if (sw, sh) != (w, h):
        c = cv2.resize(c, (sw, sh), interpolation=cv2.INTER_AREA)
        dd = cv2.resize(dd, (sw, sh), interpolation=cv2.INTER_NEAREST)
    return c, dd


def build_dataset(session: SessionFrames, labels: pd.DataFrame, train_labels: pd.DataFrame, names: list[str],
                  margin_px: int, scale: float, progress: bool = True) -> tuple[dict, dict]:
    """The arrays of a session's frames (registered, cropped, scaled) and their targets, and the
    meta that describes them (:mod:`eegexp.artifacts.dataset`)."""
    camera = session.camera
    box = crop_box(train_labels[~train_labels["electrode"].isin(FIDUCIALS)], margin_px, camera.depth.shape)  # the
    #   electrodes' window (the fiducials, at the ears, would widen it; their targets may lie outside)
    frames, uv, xyz, visible = label_arrays(labels, names)
    good = np.isfinite(uv).all((1, 2)) & np.isfinite(xyz).all((1, 2))
    for f in frames[~good]:
        log.warning("frame %d: a label is not finite (no depth at all?); left out of the dataset", f)
    frames, uv, xyz, visible = frames[good], uv[good], xyz[good], visible[good]
    u0, v0, w, h = box
    sw, sh = max(1, int(round(w * scale))), max(1, int(round(h * scale)))
    rgb = np.zeros((len(frames), sh, sw, 3), np.uint8)
    depth = np.zeros((len(frames), sh, sw), np.uint16)
    for k, fr in enumerate(tqdm(frames, desc=f"dataset {session.name}", unit="frame", disable=not progress,
                                mininterval=1.0)):
        rgb[k], depth[k] = crop_frame(session.load_color(int(fr)), session.load_depth(int(fr)), camera, box, (sh, sw))
    arrays = {"rgb": rgb, "depth": depth, "targets_2d": to_crop(uv, box), "targets_3d": xyz, "visible": visible}
    meta = {
        "session": session.name, "frames": [int(f) for f in frames], "electrodes": names,
        "crop_box": {"u0": u0, "v0": v0, "width": w, "height": h}, "scale": scale, "input_size": [sh, sw],
        "units": {"targets_2d": "px inside the unscaled crop", "targets_3d": "mm in K", "depth": "mm"},
    }
    return arrays, meta


def build_split(name: str, parts: list[tuple[SessionFrames, pd.DataFrame]], train_labels: pd.DataFrame, names: list[str],
                margin_px: int, scale: float, progress: bool = True) -> tuple[dict, dict]:
    """A split of several sessions: each session's arrays (:func:`build_dataset`, in one crop
    window fixed by ``train_labels``) one after another, and a meta whose ``sessions`` names each row's.
    A split of one session is that session's dataset, exactly."""
    built = [build_dataset(c, lab, train_labels, names, margin_px, scale, progress) for c, lab in parts]
    if len(built) == 1:
        return built[0]
    arrays = {k: np.concatenate([a[k] for a, _ in built]) for k in built[0][0]}
    meta = dict(built[0][1])
    meta["session"] = name
    meta["frames"] = [f for _, m in built for f in m["frames"]]
    meta["sessions"] = [m["session"] for _, m in built for _ in m["frames"]]
    return arrays, meta


def targets_of(ds: dict, target: str) -> np.ndarray:
    """(F, N*k) float targets: pixels in the crop (2d) or mm in K (3d)."""
    t = np.asarray(ds[f"targets_{target}"], dtype=np.float32)
    return t.reshape(len(t), -1)


def split(n: int, val_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Seeded train/validation split of the train session's frames (indices)."""
    perm = np.random.default_rng([seed, 51]).permutation(n)
    n_val = max(1, int(round(val_fraction * n)))
    if n - n_val < 1:
        raise ConfigError(f"train.val_fraction: {val_fraction} leaves no training frames of {n}")
    return np.sort(perm[n_val:]), np.sort(perm[:n_val])


def planes(ds: dict, idx: np.ndarray, modality: str) -> tuple:
    """The color and depth rows a batch needs (only those its modality uses are read; None otherwise)."""
    return tuple(ds[p][idx] if p in MODALITIES[modality] else None for p in ("rgb", "depth"))


def batches(idx: np.ndarray, size: int, rng: np.random.Generator | None):
    order = rng.permutation(idx) if rng is not None else idx
    for i in range(0, len(order), size):
        yield np.sort(order[i : i + size])  # sorted: memory-mapped reads go forward


