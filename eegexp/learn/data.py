"""The data side of learning (paper 2.3): the crop window, frames as the networks see them,
label tables to target arrays, the train/validation split and batches.

Pixels: ``u`` column, ``v`` row, in the depth camera K's (registered) image; a crop box is
``(u0, v0, width, height)`` in those pixels. 3D targets are mm in K.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass

import cv2
import numpy as np
import pandas as pd
from tqdm import tqdm

from ..core.camera import PinholeCamera, RGBDCamera, register_color_to_depth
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


@dataclass(frozen=True)
class Window:
    """Where a network looks in one camera's frames: the crop ``box`` (u0, v0, width, height; px of that
    camera's depth image), and how its 2D outputs map to that image. A network's 2D targets are pixels of
    the camera it learned on, inside its crop; on that camera ``scale`` is 1 and ``origin`` the box's
    corner. On another camera at the same place (:func:`transfer_window`) a pixel of the learning camera is
    ``scale`` (sx, sy) of this one's and the crop's corner lies at ``origin`` (exact, the box rounded)."""

    box: tuple[int, int, int, int]
    scale: tuple[float, float] = (1.0, 1.0)
    origin: tuple[float, float] | None = None

    @property
    def corner(self) -> np.ndarray:
        return np.array(self.box[:2] if self.origin is None else self.origin, dtype=float)

    def to_crop(self, uv: np.ndarray) -> np.ndarray:
        """This camera's image pixels (..., 2) to the network's 2D units."""
        return (np.asarray(uv, dtype=float) - self.corner) / np.array(self.scale, dtype=float)

    def from_crop(self, p: np.ndarray) -> np.ndarray:
        """The network's 2D outputs (..., 2) to this camera's image pixels."""
        return np.asarray(p, dtype=float) * np.array(self.scale, dtype=float) + self.corner

    @property
    def transferred(self) -> bool:
        return self.origin is not None or tuple(self.scale) != (1.0, 1.0)

    def to_meta(self) -> dict:
        """A dataset meta's record of a transferred window (``camera_transfer``, beside its ``crop_box``)."""
        return {"scale": [float(x) for x in self.scale], "origin": [float(x) for x in self.corner]}


def crop_box_of(meta: dict) -> tuple[int, int, int, int]:
    """``(u0, v0, width, height)`` of a dataset meta's or a checkpoint's ``crop_box``."""
    b = meta["crop_box"]
    return int(b["u0"]), int(b["v0"]), int(b["width"]), int(b["height"])


def same_intrinsics(a: PinholeCamera, b: PinholeCamera) -> bool:
    """Whether two depth cameras' images are the same pixels (size, focal lengths, principal point)."""
    return (a.width, a.height) == (b.width, b.height) and bool(np.allclose([a.fx, a.fy, a.cx, a.cy],
                                                                           [b.fx, b.fy, b.cx, b.cy]))


def transfer_window(box: tuple[int, int, int, int], src: PinholeCamera, dst: PinholeCamera,
                    where: str = "the window") -> Window:
    """The window ``box`` of camera ``src``'s images in the images of ``dst``, a camera at the same place
    (the simulator's presets at the Kinect's; a lab's camera on the same mount): the same rays, so the
    same part of the scene, in ``dst``'s pixels through both cameras' focal lengths and principal points
    (their distortions left out: a few pixels at a wide window's edge). Identity on the same intrinsics."""
    if same_intrinsics(src, dst):
        return Window(tuple(int(b) for b in box))
    sx, sy = dst.fx / src.fx, dst.fy / src.fy
    ou, ov = dst.cx + (box[0] - src.cx) * sx, dst.cy + (box[1] - src.cy) * sy
    u0, v0 = int(round(ou)), int(round(ov))
    w, h = max(1, int(round(box[2] * sx))), max(1, int(round(box[3] * sy)))
    if u0 < 0 or v0 < 0 or u0 + w > dst.width or v0 + h > dst.height:
        raise ArtifactError(f"{where}: the crop {tuple(box)} of a {src.width}x{src.height} camera lies at "
                            f"({u0}, {v0}, {w}, {h}), outside this camera's {dst.width}x{dst.height} image")
    return Window((u0, v0, w, h), (sx, sy), (ou, ov))


def model_window(ck: dict, camera: PinholeCamera, where: str) -> Window:
    """The window of a trained model (its checkpoint ``ck``) on frames of ``camera``: its crop where the
    camera is the one it learned on (``depth_camera``; a checkpoint without one: assumed the same),
    transferred to another camera's pixels otherwise."""
    box = crop_box_of(ck)
    if ck.get("depth_camera") is None:
        H, W = camera.shape
        if box[0] + box[2] > W or box[1] + box[3] > H:
            raise ArtifactError(f"{where}: {W}x{H} frames are smaller than the model's crop {box} (another camera?)")
        return Window(box)
    return transfer_window(box, PinholeCamera.from_dict(ck["depth_camera"], f"{where}: the model's depth_camera"),
                           camera, where)


def dataset_window(meta: dict) -> Window:
    """The window a dataset's frames were cropped in (its ``crop_box``, and ``camera_transfer`` where the
    session's camera is not the train split's)."""
    t = meta.get("camera_transfer")
    if t is None:
        return Window(crop_box_of(meta))
    return Window(crop_box_of(meta), tuple(t["scale"]), tuple(t["origin"]))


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


def input_size(box: tuple[int, int, int, int], scale: float) -> tuple[int, int]:
    """(h, w) of the networks' inputs: the window of the train split's camera, scaled."""
    return max(1, int(round(box[3] * scale))), max(1, int(round(box[2] * scale)))


def crop_frames(session: SessionFrames, frames, window: Window, size: tuple[int, int],
                progress: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """(F, h, w, 3) color and (F, h, w) depth of ``frames`` of a session, cropped to ``window`` and
    resized to ``size`` (h, w)."""
    sh, sw = size
    rgb = np.zeros((len(frames), sh, sw, 3), np.uint8)
    depth = np.zeros((len(frames), sh, sw), np.uint16)
    for k, fr in enumerate(tqdm(frames, desc=f"dataset {session.name}", unit="frame", disable=not progress,
                                mininterval=1.0)):
        rgb[k], depth[k] = crop_frame(session.load_color(int(fr)), session.load_depth(int(fr)), session.camera,
                                      window.box, size)
    return rgb, depth


def window_meta(window: Window, session: SessionFrames, reference: PinholeCamera, scale: float,
                size: tuple[int, int]) -> dict:
    """The keys of a dataset meta that say where its frames were cropped and what its 2D targets mean."""
    u0, v0, w, h = window.box
    meta = {"crop_box": {"u0": u0, "v0": v0, "width": w, "height": h}, "scale": scale, "input_size": list(size),
            "depth_camera": session.camera.depth.to_dict()}
    if window.transferred:
        meta["camera_transfer"] = {"from": reference.to_dict(), **window.to_meta()}
    return meta


def finite_label_arrays(labels: pd.DataFrame, names: list[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`label_arrays` without the frames that have a label that is not finite (a warning each)."""
    frames, uv, xyz, visible = label_arrays(labels, names)
    good = np.isfinite(uv).all((1, 2)) & np.isfinite(xyz).all((1, 2))
    for f in frames[~good]:
        log.warning("frame %d: a label is not finite (no depth at all?); left out of the dataset", f)
    return frames[good], uv[good], xyz[good], visible[good]


def build_dataset(session: SessionFrames, labels: pd.DataFrame, train_labels: pd.DataFrame, names: list[str],
                  margin_px: int, scale: float, progress: bool = True,
                  reference: PinholeCamera | None = None) -> tuple[dict, dict]:
    """The arrays of a session's frames (registered, cropped, scaled) and their targets, and the
    meta that describes them (:mod:`eegexp.artifacts.dataset`). ``reference``: the depth camera of the
    train split, whose labels' pixels fix the window (default: this session's); a session of another
    camera is cropped where the same window lies in its images (:func:`transfer_window`), at the same
    input size, its 2D targets in the reference camera's pixels."""
    camera = session.camera
    reference = reference or camera.depth
    box = crop_box(train_labels[~train_labels["electrode"].isin(FIDUCIALS)], margin_px, reference.shape)  # the
    #   electrodes' window (the fiducials, at the ears, would widen it; their targets may lie outside)
    window = transfer_window(box, reference, camera.depth, f"session {session.name}")
    frames, uv, xyz, visible = finite_label_arrays(labels, names)
    size = input_size(box, scale)
    rgb, depth = crop_frames(session, frames, window, size, progress)
    arrays = {"rgb": rgb, "depth": depth, "targets_2d": window.to_crop(uv), "targets_3d": xyz, "visible": visible}
    meta = {
        "session": session.name, "frames": [int(f) for f in frames], "electrodes": names,
        **window_meta(window, session, reference, scale, size),
        "units": {"targets_2d": "px inside the unscaled crop (of the train split's camera)", "targets_3d": "mm in K",
                  "depth": "mm"},
    }
    return arrays, meta


def build_split(name: str, parts: list[tuple[SessionFrames, pd.DataFrame]], train_labels: pd.DataFrame, names: list[str],
                margin_px: int, scale: float, progress: bool = True,
                reference: PinholeCamera | None = None) -> tuple[dict, dict]:
    """A split of several sessions: each session's arrays (:func:`build_dataset`, in one crop
    window fixed by ``train_labels``) one after another, and a meta whose ``sessions`` names each row's.
    A split of one session is that session's dataset, exactly. Its sessions share a camera."""
    built = [build_dataset(c, lab, train_labels, names, margin_px, scale, progress, reference) for c, lab in parts]
    if len(built) == 1:
        return built[0]
    windows = {json.dumps([m["crop_box"], m.get("camera_transfer")], sort_keys=True) for _, m in built}
    if len(windows) > 1:
        raise ConfigError(f"dataset.splits.{name}: its sessions {[m['session'] for _, m in built]} are of different "
                          "cameras (one window each); make a split of each")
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


