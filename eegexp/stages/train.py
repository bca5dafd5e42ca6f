"""Train stage (paper 2.3): one CNN of the grid {arch} x {modality} x {target}.

``python -m eegexp train model=densenet121 modality=rgbd target=3d``
``python -m eegexp train -m model=densenet121,seresnext50 modality=rgb,d,rgbd target=2d,3d``
``python -m eegexp train -m model=densenet121 modality=rgbd target=3d hydra/sweeper=eegexp_optuna``

A timm model (``in_chans`` 3 / 1 / 4, ``num_classes`` N*2 or N*3) regresses the electrode
positions from the cropped frame (:mod:`eegexp.learn.loop`). Writes, in
``runs/{arch}-{modality}-{target}/``: model.pt, history.csv, train.json, and best.pt / last.pt
(:mod:`eegexp.artifacts.runs`). A search over the training settings (Optuna's sweeper, or any sweeper
but Hydra's basic one, which sweeps the grid's choices into their own run folders) trains each trial in
its job folder of the sweep, and the app returns the trial's objective, its best validation loss.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf, open_dict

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


BASIC_SWEEPER = "hydra._internal.core_plugins.basic_sweeper.BasicSweeper"


def search_trial_dir() -> Path | None:
    """The job folder of a search's trial (a multirun under a sweeper other than the basic one), in which
    the trial trains: every trial is the same run of the grid with other settings, and the grid's run
    folder is not a trial's to overwrite. None outside a search."""
    if not HydraConfig.initialized():
        return None
    hc = HydraConfig.get()
    if hc.mode != RunMode.MULTIRUN or hc.sweeper.get("_target_", BASIC_SWEEPER) == BASIC_SWEEPER:
        return None
    return Path(hc.runtime.output_dir)


@hydra.main(version_base="1.3", config_path=CONF_PATH, config_name="config")
def app(cfg: DictConfig) -> float:
    trial = search_trial_dir()
    if trial is not None:
        with open_dict(cfg):  # multirun/train/<trial>/<arch>-<modality>-<target>/
            cfg.out_dir = str(trial / Path(cfg.out_dir).name)
    return float(run_stage("train", train, cfg)["best_val_loss"])  # a search's objective


def main() -> None:
    run_app("train", app)


if __name__ == "__main__":
    main()
