"""The training loop (paper 2.3): MSE on standardized targets, Adam, the learning rate stepped down
every ``train.lr_step_epochs``; resumable from its last checkpoint, with the best-validation
weights kept, so a killed or rerun training loses nothing already trained. The same loop fine-tunes
a trained network (:class:`Start`: its weights and standardization, layers frozen) on targets that
may be missing (NaN: an electrode a manual label does not show), which the loss leaves out; the training
batches' colours may be augmented (``train.augment``: learn.augment)."""

from __future__ import annotations

import json
import logging
import math
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np
import torch
from tqdm import tqdm

from ..core.data import COORDS
from ..core.errors import EegexpError
from .augment import photometric
from .data import batches, in_chans, planes, split, targets_of
from .inputs import input_stats, make_inputs
from .models import make_model, precision_name, resolve_device, resolve_precision, weights_file
from .settings import FREEZE, ModelSettings, TrainSettings

log = logging.getLogger("eegexp.train")


class TrainingError(EegexpError):
    """Training cannot go on (a non-finite loss)."""


class RunStore(Protocol):
    """Where a run's training keeps what it has done (the stage passes the run's folder,
    :class:`eegexp.artifacts.runs.RunFiles`): the loop itself opens no file."""

    name: str

    def checkpoint(self, device) -> dict | None:
        """The last epoch's checkpoint, None where there is none."""

    def save_best(self, model: dict) -> None:
        """The weights of the best validation loss yet, with all that is needed to use them."""

    def save_epoch(self, checkpoint: dict, history: list[dict]) -> None:
        """The state to resume from after an epoch, and the history so far."""

    def finish(self, history: list[dict], summary: dict) -> None:
        """The finished run: its best weights published, its history and summary."""


@dataclass(frozen=True)
class RunSpec:
    """What one run of the grid trains: its network, its input modality (rgb, d, rgbd), its target
    (2d px, 3d mm), and where ImageNet weights are looked for (``weights_dir``, or none)."""

    model: ModelSettings
    modality: str
    target: str
    weights_dir: str | None = None


@dataclass(frozen=True)
class Start:
    """Where a training starts other than from a new network: a trained checkpoint ``init`` (its weights,
    and its inputs' and targets' standardization, kept so its outputs mean what they meant) and what of it
    stays: ``freeze`` none (every layer learns), bn (the batch-norm layers keep their statistics and
    weights: a few frames' batches would replace them), backbone (only the classifier learns)."""

    init: dict
    freeze: str = "none"

    def __post_init__(self) -> None:
        if self.freeze not in FREEZE:
            raise ValueError(f"freeze: {self.freeze!r} is none of {FREEZE}")


@dataclass(frozen=True)
class Feed:
    """How batches of the dataset become the network's inputs on the device."""

    modality: str
    mean: list
    std: list
    device: torch.device
    channels_last: bool
    amp_dtype: torch.dtype | None

    def inputs(self, ds: dict, idx: np.ndarray, augment: str | None = None,
               rng: np.random.Generator | None = None) -> torch.Tensor:
        """The batch ``idx``, its colour planes augmented where ``augment`` names how (learn.augment)."""
        rgb, depth = planes(ds, idx, self.modality)
        if augment is not None and rgb is not None:
            rgb = photometric(rgb, rng)
        return make_inputs(rgb, depth, self.modality, self.mean, self.std, self.device, self.channels_last)

    def autocast(self):
        return torch.autocast(self.device.type, dtype=self.amp_dtype, enabled=self.amp_dtype is not None)


@dataclass
class _Training:
    """A run's training state: the network, its optimizer and schedule, the standardized targets."""

    model: torch.nn.Module
    opt: torch.optim.Optimizer
    sched: torch.optim.lr_scheduler.LRScheduler
    scaler: torch.amp.GradScaler
    feed: Feed
    yt: torch.Tensor
    y_std: np.ndarray
    norm: dict
    train_idx: np.ndarray
    val_idx: np.ndarray
    rng: np.random.Generator
    n_outputs: int
    mask: torch.Tensor | None = None  # (F, outputs) bool: the targets there are, where some are missing
    freeze: str = "none"
    history: list[dict] = field(default_factory=list)
    start: int = 1
    best_val: float = math.inf
    best_epoch: int = 0


def _target_stats(Y: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Mean and std of each output over the training rows, missing targets (NaN) left out; an output with
    none at all takes its coordinate's over all electrodes (one of ``k`` coordinates)."""
    if np.isfinite(Y).all():
        return Y.mean(0), Y.std(0) + 1e-6
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        mean, std = np.nanmean(Y, 0), np.nanstd(Y, 0)
        for c in range(k):
            col = Y[:, c::k]
            empty = ~np.isfinite(mean[c::k])
            mean[c::k][empty], std[c::k][empty] = np.nanmean(col), np.nanstd(col)
    if not np.isfinite(mean).all():
        raise TrainingError("no target of the training frames is there (every label missing)")
    return mean.astype(np.float32), std.astype(np.float32) + 1e-6


def _prepare(ds: dict, run: RunSpec, s: TrainSettings, name: str, start: Start | None = None) -> _Training:
    """The network (seeded, or ``start``'s), the data split and the standardization, the optimizer and the
    schedule."""
    torch.manual_seed(int(s.seed))
    device = resolve_device(s.device)
    n_outputs = len(ds["meta"]["electrodes"]) * len(COORDS[run.target])
    Y = targets_of(ds, run.target)
    train_idx, val_idx = split(len(Y), float(s.val_fraction), int(s.seed))
    model = make_model(run.model, in_chans(run.modality), n_outputs, run.weights_dir).to(device)
    if start is None:
        y_mean, y_std = _target_stats(Y[train_idx], len(COORDS[run.target]))
        mean, std = input_stats(model, ds["depth"], train_idx, run.modality)
    else:
        model.load_state_dict(start.init["state_dict"])
        n = start.init["norm"]
        mean, std = n["input_mean"], n["input_std"]
        y_mean, y_std = np.asarray(n["target_mean"], np.float32), np.asarray(n["target_std"], np.float32)
        if start.freeze == "backbone":
            head = {id(p) for p in model.get_classifier().parameters()}
            for p in model.parameters():
                p.requires_grad_(id(p) in head)
        elif start.freeze == "bn":
            for m in _batch_norms(model):
                m.requires_grad_(False)
    channels_last = bool(s.channels_last) and device.type == "cuda"
    if channels_last:
        model = model.to(memory_format=torch.channels_last)
    amp_dtype = resolve_precision(str(s.precision), device)
    if amp_dtype is not None:
        log.info("%s: %s autocast on %s (train.precision=%s)", name, precision_name(amp_dtype), device, s.precision)
    scaler = torch.amp.GradScaler("cuda", enabled=amp_dtype == torch.float16)
    opt = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=float(s.lr))
    sched = torch.optim.lr_scheduler.StepLR(opt, step_size=int(s.lr_step_epochs), gamma=float(s.lr_gamma))
    finite = np.isfinite(Y)
    mask = None if finite.all() else torch.from_numpy(finite)
    yt = torch.from_numpy(np.where(finite, (Y - y_mean) / y_std, 0.0)).float()
    norm = {"input_mean": list(mean), "input_std": list(std), "target_mean": y_mean.tolist(),
            "target_std": y_std.tolist()}
    return _Training(model, opt, sched, scaler, Feed(run.modality, mean, std, device, channels_last, amp_dtype), yt,
                     y_std, norm, train_idx, val_idx, np.random.default_rng([int(s.seed), 53]), n_outputs, mask,
                     start.freeze if start is not None else "none")


def _loss(p: torch.Tensor, y: torch.Tensor, m: torch.Tensor | None) -> torch.Tensor:
    """MSE over the targets there are (``m``; all where None)."""
    if m is None:
        return torch.nn.functional.mse_loss(p, y)
    m = m.to(p.dtype)
    return ((p - y) ** 2 * m).sum() / m.sum().clamp(min=1.0)


def _train_mode(t: _Training) -> None:
    """The network in training mode, but for the batch-norm layers a fine-tuning keeps (Start.freeze)."""
    t.model.train()
    if t.freeze != "none":
        for m in _batch_norms(t.model):
            m.eval()


def _batch_norms(model: torch.nn.Module) -> list[torch.nn.Module]:
    return [m for m in model.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)]


def _resume(t: _Training, store: RunStore, fingerprint: str, epochs: int) -> None:
    """Continue from the last checkpoint where it is this config's (``fingerprint``) and not past ``epochs``."""
    ck = store.checkpoint(t.feed.device)
    if ck is None:
        return
    if ck["fingerprint"] != fingerprint:
        log.warning("%s: checkpoint of another config; training from scratch", store.name)
    elif ck["finished"] and ck["epoch"] < epochs:
        log.warning("%s: a finished run's checkpoint (no state to resume from) before the last epoch; "
                    "training from scratch", store.name)
    else:
        if not ck["finished"]:
            t.model.load_state_dict(ck["model"])
            t.opt.load_state_dict(ck["optimizer"])
            t.sched.load_state_dict(ck["scheduler"])
            torch.set_rng_state(ck["torch_rng"].cpu())
            t.rng.bit_generator.state = json.loads(ck["numpy_rng"])
        t.history, t.best_val, t.best_epoch = ck["history"], ck["best_val"], ck["best_epoch"]
        t.start = ck["epoch"] + 1
        log.info("resuming %s after epoch %d", store.name, ck["epoch"])


def _train_epoch(t: _Training, ds: dict, s: TrainSettings, epoch: int, n_steps: int, bar, name: str) -> list[float]:
    """One pass over (at most ``n_steps`` batches of) the training frames; the batches' losses."""
    _train_mode(t)
    losses = []
    for step, idx in enumerate(batches(t.train_idx, int(s.batch_size), t.rng)):
        if step >= n_steps:
            break
        x = t.feed.inputs(ds, idx, s.augment, t.rng)
        y = t.yt[idx].to(t.feed.device)
        m = t.mask[idx].to(t.feed.device) if t.mask is not None else None
        with t.feed.autocast():
            loss = _loss(t.model(x).float(), y, m)
        if not torch.isfinite(loss):
            raise TrainingError(f"{name}: epoch {epoch} step {step}: the loss is {loss.item()}; lower train.lr or "
                                f"check the dataset in {s.dataset_dir}")
        t.opt.zero_grad(set_to_none=True)
        t.scaler.scale(loss).backward()
        t.scaler.step(t.opt)
        t.scaler.update()
        losses.append(loss.item())
        bar.update(1)
        bar.set_postfix(epoch=epoch, loss=f"{np.mean(losses):.4f}")
    return losses


def _save_epoch(t: _Training, store: RunStore, ds: dict, run: RunSpec, config: dict, fingerprint: str, epoch: int,
                val_loss: float, finished: bool) -> None:
    """The best weights where the validation loss is the best yet, then the checkpoint and the history."""
    if val_loss < t.best_val:
        t.best_val, t.best_epoch = val_loss, epoch
        store.save_best({
            "state_dict": {k: v.detach().cpu() for k, v in t.model.state_dict().items()},
            "config": config,
            "norm": t.norm, "electrodes": ds["meta"]["electrodes"], "crop_box": ds["meta"]["crop_box"],
            "depth_camera": ds["meta"].get("depth_camera"), "input_size": ds["meta"]["input_size"], "epoch": epoch, "val_loss": val_loss,
            "arch": run.model.arch, "timm_name": run.model.name, "modality": run.modality, "target": run.target,
            "in_chans": in_chans(run.modality), "n_outputs": t.n_outputs,
        })
    # after the last epoch nothing resumes: the store leaves the weights and the optimizer's state out
    store.save_epoch({
        "fingerprint": fingerprint, "epoch": epoch, "finished": finished,
        "model": t.model.state_dict(), "optimizer": t.opt.state_dict(), "scheduler": t.sched.state_dict(),
        "torch_rng": torch.get_rng_state(), "numpy_rng": json.dumps(t.rng.bit_generator.state),
        "history": t.history, "best_val": t.best_val, "best_epoch": t.best_epoch,
    }, t.history)


def fit(store: RunStore, ds: dict, run: RunSpec, s: TrainSettings, config: dict, fingerprint: str,
        progress: bool = True, start: Start | None = None, record: dict | None = None) -> dict:
    """Train one run of the grid on the dataset ``ds`` (memory-mapped arrays and meta), keeping its
    progress in ``store``; resumes from the store's checkpoint when it is of the same ``fingerprint``.
    ``config``: the composed config, stored with the weights; ``start``: a trained network to fine-tune;
    ``record``: more for the summary (an adaptation's source), with the frame ids (``ds["meta"]["frames"]``)
    trained and validated on. Returns the run's summary (train.json)."""
    name = store.name
    t = _prepare(ds, run, s, name, start)
    _resume(t, store, fingerprint, int(s.epochs))
    n_steps = math.ceil(len(t.train_idx) / int(s.batch_size))
    if s.max_steps_per_epoch:
        n_steps = min(n_steps, int(s.max_steps_per_epoch))
    # the mean predictor's validation loss: what "learning" has to beat (1 for standardized targets)
    baseline = _mean_predictor_loss(t)
    bar = tqdm(total=(int(s.epochs) - t.start + 1) * n_steps, desc=f"train {name}", unit="step",
               disable=not progress, mininterval=1.0)
    for epoch in range(t.start, int(s.epochs) + 1):
        t0 = time.perf_counter()
        losses = _train_epoch(t, ds, s, epoch, n_steps, bar, name)
        lr = t.opt.param_groups[0]["lr"]
        t.sched.step()
        val_loss, val_mae = evaluate_loss(t.model, ds, t.val_idx, t.yt, t.y_std, t.feed, int(s.batch_size), t.mask)
        t.history.append({"epoch": epoch, "lr": lr, "train_loss": float(np.mean(losses)), "val_loss": val_loss,
                          "val_mae": val_mae, "seconds": time.perf_counter() - t0})
        _save_epoch(t, store, ds, run, config, fingerprint, epoch, val_loss, epoch == int(s.epochs))
    bar.close()
    summary = {
        "run": name, "device": str(t.feed.device), "epochs": int(s.epochs), "best_epoch": t.best_epoch,
        "best_val_loss": t.best_val, "mean_predictor_val_loss": baseline,
        "train_frames": int(len(t.train_idx)), "val_frames": int(len(t.val_idx)),
        "seconds": float(sum(h["seconds"] for h in t.history)),
        "unit": "px" if run.target == "2d" else "mm", "precision": precision_name(t.feed.amp_dtype),
        "pretrained": bool((f := weights_file(run.model, run.weights_dir)) and Path(f).is_file()),
    }
    if record is not None:
        ids = np.asarray(ds["meta"]["frames"])
        summary.update(record, frames_trained=[int(f) for f in ids[t.train_idx]],
                       frames_validated=[int(f) for f in ids[t.val_idx]])
    store.finish(t.history, summary)
    log.info("%s: best val loss %.4f at epoch %d (mean predictor %.4f), %.0f s", name, t.best_val, t.best_epoch,
             baseline, summary["seconds"])
    return summary


def _mean_predictor_loss(t: _Training) -> float:
    """The validation loss of predicting the training frames' mean (where a target is missing, over those there are)."""
    if t.mask is None:
        return float(((t.yt[t.val_idx] - t.yt[t.train_idx].mean(0)) ** 2).mean())
    m_tr, m_val = t.mask[t.train_idx].float(), t.mask[t.val_idx].float()
    mean = (t.yt[t.train_idx] * m_tr).sum(0) / m_tr.sum(0).clamp(min=1.0)
    return float(_loss(mean.expand_as(t.yt[t.val_idx]), t.yt[t.val_idx], t.mask[t.val_idx])) if m_val.sum() else math.nan


@torch.no_grad()
def evaluate_loss(model, ds: dict, idx: np.ndarray, yt: torch.Tensor, y_std: np.ndarray, feed: Feed,
                  batch_size: int, mask: torch.Tensor | None = None) -> tuple[float, float]:
    """Validation MSE (standardized) and MAE in the targets' own units (px or mm), over the targets there
    are (``mask``; all where None)."""
    model.eval()
    se, ae, n = 0.0, 0.0, 0
    scale = torch.from_numpy(y_std).float().to(feed.device)
    for b in batches(idx, batch_size, None):
        x = feed.inputs(ds, b)
        with feed.autocast():
            p = model(x).float()
        y = yt[b].to(feed.device)
        m = torch.ones_like(y) if mask is None else mask[b].to(feed.device).float()
        se += float(((p - y) ** 2 * m).sum())
        ae += float(((p - y).abs() * scale * m).sum())
        n += float(m.sum())
    return (se / n, ae / n) if n else (math.nan, math.nan)
