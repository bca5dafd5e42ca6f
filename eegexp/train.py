"""Train stage (paper 2.3): one CNN of the grid {arch} x {modality} x {target}.

``python -m eegexp.train model=densenet121 modality=rgbd target=3d``
``python -m eegexp.train -m model=densenet121,seresnext50 modality=rgb,d,rgbd target=2d,3d``

A timm model (``in_chans`` 3 / 1 / 4, ``num_classes`` N*2 or N*3) regresses the electrode
positions from the cropped frame: MSE on standardized targets, Adam, the learning rate
stepped down every ``train.lr_step_epochs``. Writes, in ``runs/{arch}-{modality}-{target}/``:
``model.pt`` (the best-validation weights, the config and the normalization statistics;
``torch.load(weights_only=True)`` reads it), ``history.csv`` (epoch, lr, train_loss,
val_loss, val_mae, seconds), ``train.json`` (summary), and ``last.pt`` and ``best.pt``: the
checkpoint a killed run resumes from and the best weights, kept so that a rerun loses
nothing already trained.
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
import math
import time
import warnings
from pathlib import Path

import hydra
import numpy as np
import pandas as pd
import torch
from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

from .app import CONF_PATH, run_stage
from .dataset import load_dataset
from .errors import ConfigError, EegexpError
from .io import atomic_write_bytes, write_csv, write_json

log = logging.getLogger("eegexp.train")

HISTORY_COLUMNS = ["epoch", "lr", "train_loss", "val_loss", "val_mae", "seconds"]
CHANNELS = {"rgb": 3, "d": 1, "rgbd": 4}


class TrainingError(EegexpError):
    """Training cannot go on (a non-finite loss, a broken checkpoint)."""


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        dev = torch.device(name)
    except RuntimeError:
        raise ConfigError(f"train.device: {name!r} is not a torch device") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError("train.device: cuda requested but no CUDA device is available")
    return dev


def weights_file(model_cfg, weights_dir: str | None) -> str | None:
    """The local ImageNet weights of a model: ``model.pretrained_file``, else ``{weights_dir}/{name}.pth``."""
    if model_cfg.pretrained_file:
        return str(model_cfg.pretrained_file)
    if weights_dir:
        for ext in (".pth", ".safetensors", ".bin"):
            p = Path(weights_dir) / f"{model_cfg.name}{ext}"
            if p.is_file():
                return str(p)
        return str(Path(weights_dir) / f"{model_cfg.name}.pth")
    return None


def make_model(model_cfg, in_chans: int, n_outputs: int, weights_dir: str | None = None) -> torch.nn.Module:
    """``timm.create_model`` with ImageNet weights from a local file when one is given and exists,
    else random initialization with one warning."""
    import timm

    if not timm.is_model(model_cfg.name):
        raise ConfigError(f"model.name: {model_cfg.name!r} is not a timm model (timm.list_models() lists them)")
    file = weights_file(model_cfg, weights_dir)
    kwargs = dict(in_chans=in_chans, num_classes=n_outputs)
    if file and Path(file).is_file():
        # timm adapts the first convolution to 1 or 4 input channels
        return timm.create_model(model_cfg.name, pretrained=True, pretrained_cfg_overlay=dict(file=str(file)), **kwargs)
    reason = f"the weights file {file!r} does not exist" if file else "no model.pretrained_file or weights_dir given"
    warnings.warn(
        f"{model_cfg.name}: {reason}; starting from random weights. The paper's setting needs ImageNet "
        "weights (README: 'Pretrained weights').", stacklevel=2,
    )
    return timm.create_model(model_cfg.name, pretrained=False, **kwargs)


def input_stats(model: torch.nn.Module, depth: np.ndarray, train_idx: np.ndarray, modality: str) -> tuple[list, list]:
    """Per-channel mean and std that fit the modality: the model's ImageNet statistics for color
    (on a 0..1 scale), the training set's own for depth (mm, valid pixels only)."""
    cfg = getattr(model, "pretrained_cfg", {}) or {}
    mean_c = list(cfg.get("mean", (0.485, 0.456, 0.406)))[:3]
    std_c = list(cfg.get("std", (0.229, 0.224, 0.225)))[:3]
    sample = np.asarray(depth[np.sort(train_idx[: min(len(train_idx), 500)])], dtype=np.float64)
    valid = sample[sample > 0]
    mean_d, std_d = (float(valid.mean()), float(valid.std()) or 1.0) if valid.size else (0.0, 1.0)
    if modality == "rgb":
        return mean_c, std_c
    if modality == "d":
        return [mean_d], [std_d]
    return mean_c + [mean_d], std_c + [std_d]


def make_inputs(rgb: np.ndarray, depth: np.ndarray, modality: str, mean: list, std: list, device: torch.device,
                channels_last: bool = False) -> torch.Tensor:
    """A normalized (B, C, h, w) float batch from uint8 color and uint16 depth, on ``device``.
    Missing depth (0) becomes 0 after normalization, the mean of the valid depths."""
    parts = []
    if modality in ("rgb", "rgbd"):
        # a writable contiguous copy only where needed (memory-mapped datasets are read-only)
        parts.append(torch.from_numpy(np.require(rgb, requirements=["C", "W"])).to(device).permute(0, 3, 1, 2).float()
                     / 255.0)
    if modality in ("d", "rgbd"):
        d = torch.from_numpy(np.ascontiguousarray(depth).astype(np.float32)).to(device)[:, None]
        parts.append(d)
    x = torch.cat(parts, 1) if len(parts) > 1 else parts[0]
    m = torch.tensor(mean, device=device).view(1, -1, 1, 1)
    s = torch.tensor(std, device=device).view(1, -1, 1, 1)
    x = (x - m) / s
    if modality in ("d", "rgbd"):
        x[:, -1:][parts[-1] == 0] = 0.0
    return x.contiguous(memory_format=torch.channels_last) if channels_last else x


def targets_of(ds: dict, target: str) -> np.ndarray:
    """(F, N*k) float targets: pixels in the crop (2d) or mm in K (3d)."""
    t = np.asarray(ds["targets_2d" if target == "2d" else "targets_3d"], dtype=np.float32)
    return t.reshape(len(t), -1)


def split(n: int, val_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Seeded train/validation split of the train session's frames (indices)."""
    perm = np.random.default_rng([seed, 51]).permutation(n)
    n_val = max(1, int(round(val_fraction * n)))
    if n - n_val < 1:
        raise ConfigError(f"train.val_fraction: {val_fraction} leaves no training frames of {n}")
    return np.sort(perm[n_val:]), np.sort(perm[:n_val])


def _fingerprint(cfg: DictConfig) -> str:
    keys = ("model", "modality", "target", "train", "dataset")
    parts = {k: OmegaConf.to_container(cfg[k], resolve=True) for k in keys}
    return hashlib.sha256(json.dumps(parts, sort_keys=True).encode()).hexdigest()[:16]


def _save(path: Path, obj) -> None:
    buf = io.BytesIO()
    torch.save(obj, buf)
    atomic_write_bytes(path, buf.getvalue())


def _arrays(ds: dict, idx: np.ndarray, modality: str) -> tuple:
    """The color and depth rows a batch needs (only those its modality uses are read)."""
    return (ds["rgb"][idx] if modality != "d" else None, ds["depth"][idx] if modality != "rgb" else None)


def _batches(idx: np.ndarray, size: int, rng: np.random.Generator | None):
    order = rng.permutation(idx) if rng is not None else idx
    for i in range(0, len(order), size):
        yield np.sort(order[i : i + size])  # sorted: memory-mapped reads go forward


def train(cfg: DictConfig, progress: bool = True) -> dict:
    """Train one run of the grid; resumes from ``last.pt`` when one of the same config is there."""
    tc = cfg.train
    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(int(tc.seed))
    device = resolve_device(tc.device)
    ds = load_dataset(tc.dataset_dir)
    modality, target = cfg.modality.name, cfg.target.name
    n_el = len(ds["meta"]["electrodes"])
    Y = targets_of(ds, target)
    train_idx, val_idx = split(len(Y), float(tc.val_fraction), int(tc.seed))
    y_mean, y_std = Y[train_idx].mean(0), Y[train_idx].std(0) + 1e-6
    model = make_model(cfg.model, CHANNELS[modality], n_el * cfg.target.dims, cfg.weights_dir).to(device)
    mean, std = input_stats(model, ds["depth"], train_idx, modality)
    channels_last = bool(tc.channels_last) and device.type == "cuda"
    if channels_last:
        model = model.to(memory_format=torch.channels_last)
    use_amp = bool(tc.amp) and device.type == "cuda"
    amp_dtype = torch.bfloat16 if use_amp and torch.cuda.is_bf16_supported() else torch.float16
    scaler = torch.amp.GradScaler("cuda", enabled=use_amp and amp_dtype == torch.float16)
    opt = torch.optim.Adam(model.parameters(), lr=float(tc.lr))
    sched = torch.optim.lr_scheduler.StepLR(opt, step_size=int(tc.lr_step_epochs), gamma=float(tc.lr_gamma))
    yt = torch.from_numpy((Y - y_mean) / y_std).float()
    fingerprint = _fingerprint(cfg)
    norm = {"input_mean": mean, "input_std": std, "target_mean": y_mean.tolist(), "target_std": y_std.tolist()}

    history: list[dict] = []
    start, best_val, best_epoch = 1, math.inf, 0
    rng = np.random.default_rng([int(tc.seed), 53])
    ckpt_path = out / "last.pt"
    if ckpt_path.exists():
        try:
            ck = torch.load(ckpt_path, map_location=device, weights_only=True)
        except Exception as e:  # a torn file cannot happen (atomic writes), a foreign one can
            raise TrainingError(f"{ckpt_path}: unreadable checkpoint ({e}); delete it to start over") from None
        if ck.get("fingerprint") == fingerprint:
            model.load_state_dict(ck["model"])
            opt.load_state_dict(ck["optimizer"])
            sched.load_state_dict(ck["scheduler"])
            torch.set_rng_state(ck["torch_rng"].cpu())
            rng.bit_generator.state = json.loads(ck["numpy_rng"])
            history, best_val, best_epoch = ck["history"], ck["best_val"], ck["best_epoch"]
            start = ck["epoch"] + 1
            log.info("resuming %s after epoch %d", out, ck["epoch"])
        else:
            log.warning("%s: checkpoint of another config; training from scratch", ckpt_path)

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
        for step, idx in enumerate(_batches(train_idx, int(tc.batch_size), rng)):
            if step >= n_steps:
                break
            x = make_inputs(*_arrays(ds, idx, modality), modality, mean, std, device, channels_last)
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
            _save(out / "best.pt", {
                "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
                "config": OmegaConf.to_container(cfg, resolve=True),
                "norm": norm, "electrodes": ds["meta"]["electrodes"], "crop_box": ds["meta"]["crop_box"],
                "input_size": ds["meta"]["input_size"], "epoch": epoch, "val_loss": val_loss,
                "arch": cfg.model.arch, "timm_name": cfg.model.name, "modality": modality, "target": target,
                "in_chans": CHANNELS[modality], "n_outputs": n_el * cfg.target.dims,
            })
        # the checkpoint first: history.csv never runs ahead of what a resumed run continues from
        _save(ckpt_path, {
            "fingerprint": fingerprint, "epoch": epoch, "model": model.state_dict(), "optimizer": opt.state_dict(),
            "scheduler": sched.state_dict(), "torch_rng": torch.get_rng_state(),
            "numpy_rng": json.dumps(rng.bit_generator.state), "history": history,
            "best_val": best_val, "best_epoch": best_epoch,
        })
        write_csv(out / "history.csv", pd.DataFrame(history, columns=HISTORY_COLUMNS))
    bar.close()
    # model.pt and history.csv are the declared outputs, which Snakemake removes before a rerun;
    # best.pt and last.pt are not, so a rerun of a finished run restores them without training
    best_path = out / "best.pt"
    if not best_path.exists():
        raise TrainingError(f"{best_path}: missing; delete {ckpt_path} to train {out.name} again")
    atomic_write_bytes(out / "model.pt", best_path.read_bytes())
    hist = pd.DataFrame(history, columns=HISTORY_COLUMNS)
    write_csv(out / "history.csv", hist)
    summary = {
        "run": out.name, "device": str(device), "epochs": int(tc.epochs), "best_epoch": best_epoch,
        "best_val_loss": best_val, "mean_predictor_val_loss": baseline,
        "train_frames": int(len(train_idx)), "val_frames": int(len(val_idx)),
        "seconds": float(hist["seconds"].sum()) if len(hist) else 0.0,
        "unit": "px" if target == "2d" else "mm",
        "pretrained": bool((f := weights_file(cfg.model, cfg.weights_dir)) and Path(f).is_file()),
    }
    write_json(out / "train.json", summary)
    log.info("%s: best val loss %.4f at epoch %d (mean predictor %.4f), %.0f s", out.name, best_val, best_epoch,
             baseline, summary["seconds"])
    return summary


@torch.no_grad()
def evaluate_loss(model, ds, idx, yt, y_std, modality, mean, std, device, channels_last, batch_size, use_amp, amp_dtype):
    """Validation MSE (standardized) and MAE in the targets' own units (px or mm)."""
    model.eval()
    se, ae, n = 0.0, 0.0, 0
    scale = torch.from_numpy(y_std).float().to(device)
    for b in _batches(idx, batch_size, None):
        x = make_inputs(*_arrays(ds, b, modality), modality, mean, std, device, channels_last)
        with torch.autocast(device.type, dtype=amp_dtype, enabled=use_amp):
            p = model(x).float()
        y = yt[b].to(device)
        se += float(((p - y) ** 2).sum())
        ae += float(((p - y).abs() * scale).sum())
        n += y.numel()
    return se / n, ae / n


@hydra.main(version_base="1.3", config_path=CONF_PATH, config_name="config")
def main(cfg: DictConfig) -> None:
    run_stage("train", train, cfg)


if __name__ == "__main__":
    main()
