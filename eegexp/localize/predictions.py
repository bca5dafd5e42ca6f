"""Each frame's electrodes as a trained network sees them: the network on every frame of a session,
its outputs as 3D points in K of the frame (a 3D model's directly; a 2D model's pixels with the depth
under them)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from tqdm import tqdm

from ..core.data import SessionFrames
from ..labels.transfer import points_at_pixels
from ..learn.data import Window, crop_frame
from ..learn.inference import predict_arrays


def network_points(runner, ck: dict, session: SessionFrames, window: Window, search_px: int,
                   batch: int = 16, progress: bool = True, per_frame: Callable | None = None
                   ) -> tuple[np.ndarray, np.ndarray, list | None]:
    """(F, N, 3) points (K of each frame, mm; NaN where a 2D model's pixel has no depth) of ``ck["electrodes"]``
    in every frame of ``session``, and their pixels (F, N, 2; a 3D model's: its points projected), ``runner``
    (:func:`eegexp.learn.inference.make_runner`) running the network on the model's ``window`` of each frame
    (:func:`eegexp.learn.data.model_window`), ``batch`` frames at a time. ``per_frame(depth, color, points)``,
    where given, is called on each frame while its images are decoded (what else needs them: a colour image
    costs more to decode than the network to run), and its results are the third item (else None)."""
    size = tuple(ck["input_size"])
    out, pixels, extra = [], [], []
    bar = tqdm(total=len(session.frames), desc="localize: predict", unit="frame", disable=not progress, mininterval=1.0)
    for k in range(0, len(session.frames), batch):
        ids = [int(f) for f in session.frames[k:k + batch]]
        depths = [session.load_depth(f) for f in ids]
        colors = [session.load_color(f) for f in ids]
        crops = [crop_frame(c, d, session.camera, window.box, size) for c, d in zip(colors, depths)]
        ds = {"rgb": np.stack([c for c, _ in crops]), "depth": np.stack([d for _, d in crops])}
        pred = predict_arrays(runner, ck, ds, getattr(runner, "input_device", None), batch_size=batch)
        for p, depth, color in zip(pred, depths, colors):
            if ck["target"] == "2d":
                uv = window.from_crop(p)
                out.append(points_at_pixels(depth, session.camera.depth, uv, search_px))
                pixels.append(uv)
            else:
                out.append(p)
                pixels.append(session.camera.depth.project(p))
            if per_frame is not None:
                extra.append(per_frame(depth, color, out[-1]))
        bar.update(len(ids))
    bar.close()
    return np.stack(out), np.stack(pixels), extra if per_frame is not None else None
