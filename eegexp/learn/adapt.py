"""A trained network carried to another domain (the paper's Discussion: a CNN pretrained on the phantom
rig adapted "to the real-world scenarios with a few new images"): the frames of the new domain it learns
from, drawn and cropped as the source network sees frames, with the targets the labels there give.

On a real subject the only labels are manual ones: the annotation tool's clicks of the electrodes a
frame shows, so a frame's targets may be missing (an electrode out of view, the fiducials nobody
clicked); the training loop leaves those out of its loss (:mod:`eegexp.learn.loop`). The frames are
cropped in the source network's window, carried to the new camera's pixels where the camera differs
(:func:`eegexp.learn.data.model_window`), at its input size, and the 2D targets are in its units: the
adapted network is a drop-in replacement of the source for evaluate, predict and localize.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ..core.data import SessionFrames
from ..core.errors import ConfigError
from .data import crop_frames, finite_label_arrays, model_window


def draw_frames(pool: np.ndarray, k: int | None, seed: int, where: str) -> np.ndarray:
    """The ``k`` frames (sorted ids) of ``pool`` an adaptation learns from: the first ``k`` of one seeded
    order, so that a smaller ``k`` is a subset of a larger one (a learning curve adds frames, it does not
    swap them); all of them where ``k`` is None."""
    pool = np.sort(np.asarray(pool, dtype=int))
    if k is None:
        return pool
    if k > len(pool):
        raise ConfigError(f"{where}: {k} frames asked for, but {len(pool)} labelled frames are there")
    return np.sort(np.random.default_rng([int(seed), 59]).permutation(pool)[:k])


def manual_targets(manual: pd.DataFrame, names: list[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Frame ids (F,), pixels (F, N, 2), 3D points (F, N, 3; NaN without depth) and clicked (F, N) of the
    manual labels (one row per clicked electrode of a frame), NaN where an electrode of ``names`` was not
    clicked."""
    frames = np.sort(manual["frame"].unique()).astype(int)
    wide = manual.set_index(["frame", "electrode"]).reindex(pd.MultiIndex.from_product([frames, names]))
    F, N = len(frames), len(names)
    uv = wide[["u", "v"]].to_numpy(float).reshape(F, N, 2)
    return frames, uv, wide[["x", "y", "z"]].to_numpy(float).reshape(F, N, 3), np.isfinite(uv).all(-1)


def generated_targets(labels: pd.DataFrame, names: list[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """As :func:`manual_targets`, of a labels table (every electrode of every frame; frames with a label
    that is not finite left out, as the dataset stage leaves them)."""
    return finite_label_arrays(labels, names)


def adaptation_data(session: SessionFrames, ck: dict, frames: np.ndarray, uv: np.ndarray, xyz: np.ndarray,
                    visible: np.ndarray, progress: bool = True) -> dict:
    """The frames ``frames`` of ``session`` (their targets ``uv``, ``xyz``, ``visible`` in the same order) as
    the training loop takes a dataset: cropped in the window of the source checkpoint ``ck`` on this
    session's camera, at its input size, with its 2D units; the meta says the source's window, which the
    adapted network keeps."""
    window = model_window(ck, session.camera.depth, f"session {session.name}")
    size = tuple(int(x) for x in ck["input_size"])
    rgb, depth = crop_frames(session, frames, window, size, progress)
    meta = {"session": session.name, "frames": [int(f) for f in frames], "electrodes": list(ck["electrodes"]),
            "crop_box": dict(ck["crop_box"]), "depth_camera": ck.get("depth_camera"), "input_size": list(size)}
    return {"rgb": rgb, "depth": depth, "targets_2d": window.to_crop(uv), "targets_3d": np.asarray(xyz, float),
            "visible": np.asarray(visible, bool), "meta": meta}
