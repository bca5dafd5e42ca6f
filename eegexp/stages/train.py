"""Train stage (paper 2.3): one CNN of the grid {arch} x {modality} x {target}.

``python -m eegexp train model=densenet121 modality=rgbd target=3d``
``python -m eegexp train -m model=densenet121,seresnext50 modality=rgb,d,rgbd target=2d,3d``

A timm model (``in_chans`` 3 / 1 / 4, ``num_classes`` N*2 or N*3) regresses the electrode
positions from the cropped frame (:mod:`eegexp.learn.loop`). Writes, in
``runs/{arch}-{modality}-{target}/``: model.pt, history.csv, train.json, and best.pt / last.pt
(:mod:`eegexp.artifacts.runs`).
"""

from __future__ import annotations

import hashlib
import json

import hydra
from omegaconf import DictConfig, OmegaConf

from ..artifacts.dataset import read_dataset
from ..artifacts.runs import RunFiles
from ..learn.loop import RunSpec, fit
from ..learn.settings import ModelSettings, TrainSettings
from . import CONF_PATH, run_app, run_stage, settings

RESUME_SECTIONS = ("model", "modality", "target", "train", "dataset")  # a checkpoint of other values restarts


def _fingerprint(cfg: DictConfig) -> str:
    parts = {k: OmegaConf.to_container(cfg[k], resolve=True) for k in RESUME_SECTIONS}
    return hashlib.sha256(json.dumps(parts, sort_keys=True).encode()).hexdigest()[:16]


def train(cfg: DictConfig, progress: bool = True) -> dict:
    """Train one run of the grid; resumes from ``last.pt`` when one of the same config is there."""
    ds = read_dataset(cfg.train.dataset_dir)
    run = RunSpec(settings(ModelSettings, cfg.model), str(cfg.modality.name), str(cfg.target.name), cfg.weights_dir)
    return fit(RunFiles(cfg.out_dir), ds, run, settings(TrainSettings, cfg.train), OmegaConf.to_container(cfg, resolve=True),
               _fingerprint(cfg), progress)


@hydra.main(version_base="1.3", config_path=CONF_PATH, config_name="config")
def app(cfg: DictConfig) -> None:
    run_stage("train", train, cfg)


def main() -> None:
    run_app("train", app)


if __name__ == "__main__":
    main()
