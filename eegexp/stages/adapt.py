"""Adapt stage (beyond the paper: its Discussion's future work): a trained run of the grid carried to
another domain, a lab's subject, from a few hand-labelled frames.

``python -m eegexp adapt session=subject model=densenet121 modality=rgbd target=3d adapt.method.k=20``

``adapt.method.mode``: adapted (the run's model.pt fine-tuned on ``k`` frames of the session's manual
labels, ``adapt.method``'s schedule and ``freeze``), scratch (a new network on the same frames and the
same schedule) or reference (a new network on the session's generated labels, ``k`` frames or all, the
train section's schedule).
The ``k`` frames are the first of one seeded order of the labelled ones (so 5 of them are among 20).
Writes a run folder, ``adapt/{session}/{run}/{mode}-k{k}/``, that evaluate, predict and localize take as
any run: model.pt, history.csv, and train.json with the source and the frames trained on.
"""

from __future__ import annotations

import hashlib
import json
import logging
from pathlib import Path

import hydra
import numpy as np
from omegaconf import DictConfig, OmegaConf

from ..artifacts import annotations, runs
from ..artifacts.capture import session_frames
from ..artifacts.labels import read_labels
from ..artifacts.layout import Layout
from ..artifacts.runs import RunFiles
from ..core.errors import ArtifactError, ConfigError
from ..learn.adapt import adaptation_data, draw_frames, generated_targets, manual_targets
from ..learn.loop import RunSpec, Start, fit
from ..learn.settings import AdaptSettings, ModelSettings, TrainSettings
from . import CONF_PATH, run_app, run_stage, settings

log = logging.getLogger("eegexp.adapt")


def _sha(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


def source_of(cfg: DictConfig) -> tuple[Path, dict]:
    """The source run's checkpoint (``adapt.source``, else the run of ``model``/``modality``/``target``),
    checked to be that run's network."""
    ac = cfg.adapt
    path = Path(ac.source) if ac.source else Layout(Path(cfg.paths.root)).run(cfg.run_name).model
    ck = runs.read_model(path)
    want = {"arch": cfg.model.arch, "modality": cfg.modality.name, "target": cfg.target.name}
    other = {k: ck[k] for k, v in want.items() if ck[k] != v}
    if other:
        raise ConfigError(f"adapt.source: {path} is a {ck['arch']}-{ck['modality']}-{ck['target']} run, not "
                          f"{cfg.run_name} ({', '.join(f'{k} {v}' for k, v in other.items())})")
    return path, ck


def adapt(cfg: DictConfig, progress: bool = True) -> dict:
    ac = cfg.adapt
    s = settings(AdaptSettings, ac.method)
    source_path, ck = source_of(cfg)
    names = list(ck["electrodes"])
    session = session_frames(ac.capture_dir)
    if s.mode == "reference":
        labels_file, kind = Path(ac.labels), "generated"
        frames, uv, xyz, visible = generated_targets(read_labels(labels_file, names), names)
    else:
        labels_file, kind = Path(ac.manual), "manual"
        if not labels_file.exists():
            raise ArtifactError(f"adapt.manual: {labels_file} not found (the manual stage, or the annotation tool's "
                                f"manual mode on {session.name})")
        manual = annotations.read_manual(labels_file)
        other = sorted(set(manual["electrode"]) - set(names))
        if other:
            raise ArtifactError(f"adapt.manual: {labels_file} labels electrodes {other[:5]} the source network "
                                f"({source_path}) does not know: the labels of another cap")
        frames, uv, xyz, visible = manual_targets(manual, names)
    missing = np.setdiff1d(frames, session.frames)
    if len(missing):
        raise ArtifactError(f"adapt: {labels_file} labels frames {missing[:5].tolist()} that {ac.capture_dir} lacks "
                            "(the labels of another session)")
    chosen = draw_frames(frames, s.k, s.seed, "adapt.method.k")
    rows = np.searchsorted(frames, chosen)
    ds = adaptation_data(session, ck, chosen, uv[rows], xyz[rows], visible[rows], progress)
    run = RunSpec(settings(ModelSettings, cfg.model), str(cfg.modality.name), str(cfg.target.name), cfg.weights_dir)
    if s.mode == "reference":  # a new network on plenty of labels, as the grid trains one
        ts = settings(TrainSettings, cfg.train)
        ts.val_fraction, ts.seed = s.val_fraction, s.seed
    else:  # adapted and scratch: the same schedule, so that what differs is the source's weights alone
        ts = TrainSettings(epochs=s.epochs, batch_size=s.batch_size, lr=s.lr, lr_step_epochs=s.lr_step_epochs,
                           lr_gamma=s.lr_gamma, augment=s.augment, val_fraction=s.val_fraction, device=cfg.train.device,
                           precision=cfg.train.precision, channels_last=cfg.train.channels_last, seed=s.seed)
    start = Start(ck, s.freeze) if s.mode == "adapted" else None
    record = {"adapt": {"source": str(source_path), "session": session.name, "mode": s.mode, "k": s.k,
                        "freeze": s.freeze if s.mode == "adapted" else None, "labels": kind,
                        "labels_file": str(labels_file)}}
    fingerprint = hashlib.sha256(json.dumps({
        "config": {k: OmegaConf.to_container(cfg[k], resolve=True) for k in ("model", "modality", "target", "train")},
        "method": OmegaConf.to_container(ac.method, resolve=True), "source": _sha(source_path),
        "labels": _sha(labels_file), "frames": chosen.tolist()}, sort_keys=True).encode()).hexdigest()[:16]
    log.info("adapt %s to %s: %s on %d %s-labelled frame(s) %s", Path(source_path).parent.name, session.name, s.mode,
             len(chosen), kind, chosen.tolist()[:10])
    return fit(RunFiles(cfg.out_dir), ds, run, ts, OmegaConf.to_container(cfg, resolve=True), fingerprint, progress,
               start, record)


@hydra.main(version_base="1.3", config_path=CONF_PATH, config_name="config")
def app(cfg: DictConfig) -> None:
    run_stage("adapt", adapt, cfg)


def main() -> None:
    run_app("adapt", app)


if __name__ == "__main__":
    main()
