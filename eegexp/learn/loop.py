"""The training loop (paper 2.3): MSE on standardized targets, Adam, the learning rate stepped down
every ``train.lr_step_epochs``; resumable from its last checkpoint, with the best-validation
weights kept, so a killed or rerun training loses nothing already trained."""

from __future__ import annotations

import json
import logging
import math
import time
from pathlib import Path

import numpy as np
import pandas as pd
import torch
from tqdm import tqdm

from ..artifacts.labels import COORDS
from ..artifacts.layout import RunDir
from ..artifacts.runs import HISTORY_COLUMNS, publish_model, read_checkpoint, write_checkpoint, write_history, write_model, write_summary
from ..core.errors import ArtifactError, EegexpError
from .data import batches, in_chans, planes, split, targets_of
from .inputs import input_stats, make_inputs
from .models import make_model, precision_name, resolve_device, resolve_precision, weights_file

log = logging.getLogger("eegexp.train")


class TrainingError(EegexpError):
    """Training cannot go on (a non-finite loss, a broken checkpoint)."""


def fit(run_dir: Path, ds: dict, model_cfg, modality: str, target: str, tc, weights_dir: str | None,
        config: dict, fingerprint: str, progress: bool = True) -> dict:
    """Train one run of the grid into ``run_dir`` on the dataset ``ds`` (memory-mapped arrays and
    meta); resumes from ``last.pt`` when one of the same ``fingerprint`` is there.

    ``model_cfg``: arch, name (timm), pretrained_file; ``tc``: the train section (epochs,
    batch_size, lr, lr_step_epochs, lr_gamma, val_fraction, device, precision, channels_last,
    max_steps_per_epoch, seed, dataset_dir); ``config``: the composed config, stored in model.pt.
    """
    out = RunDir(run_dir)
    out.path.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(int(tc.seed))
    device = resolve_device(tc.device)
    n_el = len(ds["meta"]["electrodes"])
    n_outputs = n_el * len(COORDS[target])
    Y = targets_of(ds, target)
    train_idx, val_idx = split(len(Y), float(tc.val_fraction), int(tc.seed))
    y_mean, y_std = Y[train_idx].mean(0), Y[train_idx].std(0) + 1e-6
    model = make_model(model_cfg, in_chans(modality), n_outputs, weights_dir).to(device)
    mean, std = input_stats(model, ds["depth"], train_idx, modality)
    channels_last = bool(tc.channels_last) and device.type == "cuda"
    if channels_last:
        model = model.to(memory_format=torch.channels_last)
    amp_dtype = resolve_precision(str(tc.precision), device)
    use_amp = amp_dtype is not None
    if use_amp:
        log.info("%s: %s autocast on %s (train.precision=%s)", out.name, precision_name(amp_dtype), device, tc.precision)
    scaler = torch.amp.GradScaler("cuda", enabled=amp_dtype == torch.float16)
    opt = torch.optim.Adam(model.parameters(), lr=float(tc.lr))
    sched = torch.optim.lr_scheduler.StepLR(opt, step_size=int(tc.lr_step_epochs), gamma=float(tc.lr_gamma))
    yt = torch.from_numpy((Y - y_mean) / y_std).float()
    norm = {"input_mean": mean, "input_std": std, "target_mean": y_mean.tolist(), "target_std": y_std.tolist()}

    history: list[dict] = []
    start, best_val, best_epoch = 1, math.inf, 0
    rng = np.random.default_rng([int(tc.seed), 53])
    ckpt_path = out.last
    if ckpt_path.exists():
        try:
            ck = read_checkpoint(ckpt_path, device)
        except ArtifactError as e:
            raise TrainingError(str(e)) from None
        if ck["fingerprint"] != fingerprint:
            log.warning("%s: checkpoint of another config; training from scratch", ckpt_path)
        elif ck["finished"] and ck["epoch"] < int(tc.epochs):
            log.warning("%s: a finished run's checkpoint (no state to resume from) before the last epoch; "
                        "training from scratch", ckpt_path)
        else:
            if not ck["finished"]:
                model.load_state_dict(ck["model"])
                opt.load_state_dict(ck["optimizer"])
                sched.load_state_dict(ck["scheduler"])
                torch.set_rng_state(ck["torch_rng"].cpu())
                rng.bit_generator.state = json.loads(ck["numpy_rng"])
            history, best_val, best_epoch = ck["history"], ck["best_val"], ck["best_epoch"]
            start = ck["epoch"] + 1
            log.info("resuming %s after epoch %d", out, ck["epoch"])

    n_steps = math.ceil(len(train_idx) / int(tc.batch_size))
    if tc.max_steps_per_epoch:
        n_steps = min(n_steps, int(tc.max_steps_per_epoch))
    # the mean predictor's validation loss: what "learning" has to beat (1 for standardized targets)
    baseline = float(((yt[val_idx] - yt[train_idx].mean(0)) ** 2).mean())
    bar = tqdm(total=(int(tc.epochs) - start + 1) * n_steps, desc=f"train {out.name}", unit="step",
               disable=not progress, mininterval=1.0)
    for epoch in range(start, int(tc.epochs) + 1):
        t0 = time.perf_counter()
        model.train()
        losses = []
        for step, idx in enumerate(batches(train_idx, int(tc.batch_size), rng)):
            if step >= n_steps:
                break
            x = make_inputs(*planes(ds, idx, modality), modality, mean, std, device, channels_last)
            y = yt[idx].to(device)
            with torch.autocast(device.type, dtype=amp_dtype, enabled=use_amp):
                loss = torch.nn.functional.mse_loss(model(x).float(), y)
            if not torch.isfinite(loss):
                raise TrainingError(
                    f"{out.name}: epoch {epoch} step {step}: the loss is {loss.item()}; lower train.lr or check "
                    f"the dataset in {tc.dataset_dir}"
                )
            opt.zero_grad(set_to_none=True)
            scaler.scale(loss).backward()
            scaler.step(opt)
            scaler.update()
            losses.append(loss.item())
            bar.update(1)
            bar.set_postfix(epoch=epoch, loss=f"{np.mean(losses):.4f}")
        lr = opt.param_groups[0]["lr"]
        sched.step()
        val_loss, val_mae = evaluate_loss(model, ds, val_idx, yt, y_std, modality, mean, std, device, channels_last,
                                          int(tc.batch_size), use_amp, amp_dtype)
        history.append({"epoch": epoch, "lr": lr, "train_loss": float(np.mean(losses)), "val_loss": val_loss,
                        "val_mae": val_mae, "seconds": time.perf_counter() - t0})
        if val_loss < best_val:
            best_val, best_epoch = val_loss, epoch
            write_model(out.best, {
                "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
                "config": config,
                "norm": norm, "electrodes": ds["meta"]["electrodes"], "crop_box": ds["meta"]["crop_box"],
                "input_size": ds["meta"]["input_size"], "epoch": epoch, "val_loss": val_loss,
                "arch": model_cfg.arch, "timm_name": model_cfg.name, "modality": modality, "target": target,
                "in_chans": in_chans(modality), "n_outputs": n_outputs,
            })
        # the checkpoint first: history.csv never runs ahead of what a resumed run continues from. After
        # the last epoch nothing resumes, so the weights and the optimizer's state are left out (best.pt keeps
        # the weights that count)
        write_checkpoint(ckpt_path, {
            "fingerprint": fingerprint, "epoch": epoch, "finished": epoch == int(tc.epochs),
            "model": model.state_dict(), "optimizer": opt.state_dict(), "scheduler": sched.state_dict(),
            "torch_rng": torch.get_rng_state(), "numpy_rng": json.dumps(rng.bit_generator.state),
            "history": history, "best_val": best_val, "best_epoch": best_epoch,
        })
        write_history(out.history, history)
    bar.close()
    # model.pt and history.csv are the declared outputs, which Snakemake removes before a rerun;
    # best.pt and last.pt are not, so a rerun of a finished run restores them without training
    publish_model(out.path)
    write_history(out.history, history)
    hist = pd.DataFrame(history, columns=HISTORY_COLUMNS)
    summary = {
        "run": out.name, "device": str(device), "epochs": int(tc.epochs), "best_epoch": best_epoch,
        "best_val_loss": best_val, "mean_predictor_val_loss": baseline,
        "train_frames": int(len(train_idx)), "val_frames": int(len(val_idx)),
        "seconds": float(hist["seconds"].sum()) if len(hist) else 0.0,
        "unit": "px" if target == "2d" else "mm", "precision": precision_name(amp_dtype),
        "pretrained": bool((f := weights_file(model_cfg, weights_dir)) and Path(f).is_file()),
    }
    write_summary(out.summary, summary)
    log.info("%s: best val loss %.4f at epoch %d (mean predictor %.4f), %.0f s", out.name, best_val, best_epoch,
             baseline, summary["seconds"])
    return summary


@torch.no_grad()
def evaluate_loss(model, ds, idx, yt, y_std, modality, mean, std, device, channels_last, batch_size, use_amp, amp_dtype):
    """Validation MSE (standardized) and MAE in the targets' own units (px or mm)."""
    model.eval()
    se, ae, n = 0.0, 0.0, 0
    scale = torch.from_numpy(y_std).float().to(device)
    for b in batches(idx, batch_size, None):
        x = make_inputs(*planes(ds, b, modality), modality, mean, std, device, channels_last)
        with torch.autocast(device.type, dtype=amp_dtype, enabled=use_amp):
            p = model(x).float()
        y = yt[b].to(device)
        se += float(((p - y) ** 2).sum())
        ae += float(((p - y).abs() * scale).sum())
        n += y.numel()
    return se / n, ae / n
