"""Dataset stage (paper 2.3): registered color and depth cropped to the robot workspace, with
2D and 3D targets, as memory-mapped arrays.

``python -m eegexp dataset session=train out_dir=results/tiny/dataset/train``, or a split of several
sessions: ``python -m eegexp dataset dataset.split=unseen out_dir=results/heads/dataset/unseen``

One fixed window for every session: the extent of the *training* labels' pixels plus
``dataset.margin_px`` (the paper gets 270 x 254), optionally scaled by ``dataset.scale``; a session of
another camera (a RealSense where the grid learned on the Kinect) is cropped where that window lies in
its images, at the same input size.
Writes the arrays and ``meta.json`` of :mod:`eegexp.artifacts.dataset`.
"""

from __future__ import annotations

import logging
from pathlib import Path

import hydra
import pandas as pd
from omegaconf import DictConfig

from ..artifacts.capture import session_frames
from ..artifacts.dataset import write_dataset
from ..artifacts.labels import read_labels
from ..artifacts.layout import Layout
from ..config import target_names
from ..core.errors import ConfigError
from ..learn.data import build_dataset, build_split
from . import CONF_PATH, run_app, run_stage

log = logging.getLogger("eegexp.dataset")


def split_sessions(cfg: DictConfig, split: str) -> list[str]:
    """The sessions of a split in their order in the dataset: by name (the order they are listed in is no
    part of what the split is)."""
    return sorted(cfg.dataset.splits[split].sessions)


def dataset(cfg: DictConfig, progress: bool = True) -> Path:
    dc = cfg.dataset
    names = target_names(cfg)
    L = Layout(Path(cfg.paths.root))
    if dc.split is None:  # one session, its paths given; the window in the train session's camera where it is there
        train = L.capture("train")
        reference = session_frames(train).camera.depth if train.frames_csv.exists() else None
        arrays, meta = build_dataset(session_frames(dc.capture_dir), read_labels(dc.labels, names),
                                     read_labels(dc.train_labels, names), names, int(dc.margin_px), float(dc.scale),
                                     progress, reference)
    else:  # a split of dataset.splits, its sessions' files from the layout
        if dc.split not in dc.splits:
            raise ConfigError(f"dataset.split: {dc.split!r} is not a split of dataset.splits ({list(dc.splits)})")
        train_sessions = split_sessions(cfg, "train")
        train = pd.concat([read_labels(L.labels(s), names) for s in train_sessions], ignore_index=True)
        reference = session_frames(L.capture(train_sessions[0])).camera.depth  # the camera of the train labels' pixels
        parts = [(session_frames(L.capture(s)), read_labels(L.labels(s), names)) for s in split_sessions(cfg, dc.split)]
        arrays, meta = build_split(dc.split, parts, train, names, int(dc.margin_px), float(dc.scale), progress,
                                   reference)
    write_dataset(cfg.out_dir, arrays, meta)
    b = meta["crop_box"]
    log.info("dataset %s: %d frames, crop %dx%d at (%d, %d), input %dx%d -> %s", meta["session"], len(meta["frames"]),
             b["width"], b["height"], b["u0"], b["v0"], meta["input_size"][1], meta["input_size"][0], cfg.out_dir)
    return Path(cfg.out_dir)


@hydra.main(version_base="1.3", config_path=CONF_PATH, config_name="config")
def app(cfg: DictConfig) -> None:
    run_stage("dataset", dataset, cfg)


def main() -> None:
    run_app("dataset", app)


if __name__ == "__main__":
    main()
