"""Dataset stage (paper 2.3): registered color and depth cropped to the robot workspace, with
2D and 3D targets, as memory-mapped arrays.

``python -m eegexp.dataset session=train out_dir=results/tiny/dataset/train``

One fixed window for every session: the extent of the *training* labels' pixels plus
``dataset.margin_px`` (the paper gets 270 x 254), optionally scaled by ``dataset.scale``
for small experiments. Writes, in ``out_dir``: ``rgb.npy`` (F, h, w, 3) uint8, ``depth.npy``
(F, h, w) uint16 mm, ``targets_2d.npy`` (F, N, 2) pixel coordinates inside the crop (of the
unscaled crop), ``targets_3d.npy`` (F, N, 3) mm in K, ``visible.npy`` (F, N) and
``meta.json`` (crop box, scale, frame ids, electrode names). ``np.load(..., mmap_mode="r")``
reads them, so training never waits on PNG decoding.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import cv2
import hydra
import numpy as np
import pandas as pd
from omegaconf import DictConfig
from tqdm import tqdm

from .app import CONF_PATH, run_stage
from .camera import RGBDCamera, register_color_to_depth
from .capture import frame_paths
from .errors import ArtifactError
from .io import atomic_write_bytes, read_png, write_json

log = logging.getLogger("eegexp.dataset")

ARRAYS = ("rgb", "depth", "targets_2d", "targets_3d", "visible")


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


def to_crop(uv: np.ndarray, box: tuple[int, int, int, int]) -> np.ndarray:
    """Image pixels (..., 2) to pixels inside the crop."""
    return np.asarray(uv, dtype=float) - np.array(box[:2], dtype=float)


def from_crop(uv_crop: np.ndarray, box: tuple[int, int, int, int]) -> np.ndarray:
    """Pixels inside the crop (..., 2) back to image pixels."""
    return np.asarray(uv_crop, dtype=float) + np.array(box[:2], dtype=float)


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


def _save_npy(path: Path, arr: np.ndarray) -> None:
    import io

    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(arr))
    atomic_write_bytes(path, buf.getvalue())


def build_dataset(capture_dir: Path, labels: pd.DataFrame, train_labels: pd.DataFrame, names: list[str],
                  margin_px: int, scale: float, out_dir: Path, progress: bool = True) -> dict:
    camera = RGBDCamera.load(capture_dir / "camera.json")
    box = crop_box(train_labels, margin_px, camera.depth.shape)
    frames, uv, xyz, visible = label_arrays(labels, names)
    good = np.isfinite(uv).all((1, 2)) & np.isfinite(xyz).all((1, 2))
    for f in frames[~good]:
        log.warning("frame %d: a label is not finite (no depth at all?); left out of the dataset", f)
    frames, uv, xyz, visible = frames[good], uv[good], xyz[good], visible[good]
    u0, v0, w, h = box
    sw, sh = max(1, int(round(w * scale))), max(1, int(round(h * scale)))
    rgb = np.zeros((len(frames), sh, sw, 3), np.uint8)
    depth = np.zeros((len(frames), sh, sw), np.uint16)
    for k, fr in enumerate(tqdm(frames, desc=f"dataset {capture_dir.name}", unit="frame", disable=not progress,
                                mininterval=1.0)):
        cpath, dpath = frame_paths(capture_dir, int(fr))
        rgb[k], depth[k] = crop_frame(read_png(cpath, color=True), read_png(dpath, color=False), camera, box, (sh, sw))
    out_dir.mkdir(parents=True, exist_ok=True)
    arrays = {"rgb": rgb, "depth": depth, "targets_2d": to_crop(uv, box), "targets_3d": xyz, "visible": visible}
    for name in ARRAYS:
        _save_npy(out_dir / f"{name}.npy", arrays[name])
    meta = {
        "session": capture_dir.name, "frames": [int(f) for f in frames], "electrodes": names,
        "crop_box": {"u0": u0, "v0": v0, "width": w, "height": h}, "scale": scale, "input_size": [sh, sw],
        "units": {"targets_2d": "px inside the unscaled crop", "targets_3d": "mm in K", "depth": "mm"},
    }
    write_json(out_dir / "meta.json", meta)  # last: its presence means the arrays are complete
    return meta


def load_dataset(folder: str | Path) -> dict:
    """The arrays of a dataset folder, memory-mapped, and its meta."""
    folder = Path(folder)
    meta_path = folder / "meta.json"
    if not meta_path.exists():
        raise ArtifactError(f"{meta_path}: not found (run the dataset stage)")
    out = {"meta": json.loads(meta_path.read_text())}
    for name in ARRAYS:
        try:
            out[name] = np.load(folder / f"{name}.npy", mmap_mode="r")
        except (FileNotFoundError, ValueError) as e:
            raise ArtifactError(f"{folder / (name + '.npy')}: unreadable ({e})") from None
    return out


def dataset(cfg: DictConfig, progress: bool = True) -> Path:
    dc = cfg.dataset
    labels_path, train_path = Path(dc.labels), Path(dc.train_labels)
    for p in (labels_path, train_path):
        if not p.exists():
            raise ArtifactError(f"{p}: not found (run the labels stage)")
    meta = build_dataset(Path(dc.capture_dir), pd.read_parquet(labels_path), pd.read_parquet(train_path),
                         list(cfg.cap.electrodes), int(dc.margin_px), float(dc.scale), Path(cfg.out_dir), progress)
    b = meta["crop_box"]
    log.info("dataset %s: %d frames, crop %dx%d at (%d, %d), input %dx%d -> %s", meta["session"], len(meta["frames"]),
             b["width"], b["height"], b["u0"], b["v0"], meta["input_size"][1], meta["input_size"][0], cfg.out_dir)
    return Path(cfg.out_dir)


@hydra.main(version_base="1.3", config_path=CONF_PATH, config_name="config")
def main(cfg: DictConfig) -> None:
    run_stage("dataset", dataset, cfg)


if __name__ == "__main__":
    main()
