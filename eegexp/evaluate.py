"""Evaluate stage (paper 2.3, Table 1): one trained run on the test session.

``python -m eegexp.evaluate model=densenet121 modality=rgbd target=3d``

Predicts every test frame, and measures the predictions against the generated labels (all
electrodes, as the paper does) and against the manual labels (where an annotation exists)
with the paper's metrics (MAE, rMAE, aCC) plus per-electrode Euclidean distances; times
inference at batch 1 after a warm-up (median of ``evaluate.latency_runs``) on the device
used, and on the CPU as well. Writes ``predictions.parquet`` (frame, electrode, the
predicted u, v in image pixels or x, y, z in mm in K) and ``metrics.json`` in the run folder.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import hydra
import numpy as np
import pandas as pd
import torch
from omegaconf import DictConfig

from .app import CONF_PATH, run_stage
from .dataset import from_crop, load_dataset
from .errors import ArtifactError
from .io import read_csv, write_json
from .label_quality import to_array
from .labels import write_parquet
from .metrics import regression_metrics
from .train import _arrays, _batches, make_inputs, resolve_device

log = logging.getLogger("eegexp.evaluate")


def load_model(path: str | Path, device: torch.device) -> tuple[torch.nn.Module, dict]:
    """The network of a ``model.pt`` (weights-only load) and its metadata."""
    import timm

    path = Path(path)
    try:
        ck = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise ArtifactError(f"{path}: not found (run the train stage)") from None
    except Exception as e:
        raise ArtifactError(f"{path}: not a model file ({e})") from None
    model = timm.create_model(ck["timm_name"], pretrained=False, in_chans=ck["in_chans"], num_classes=ck["n_outputs"])
    model.load_state_dict(ck["state_dict"])
    return model.to(device).eval(), ck


@torch.no_grad()
def predict(model: torch.nn.Module, ck: dict, ds: dict, device: torch.device, batch_size: int = 16) -> np.ndarray:
    """Predictions (F, N, k) in the targets' own units: crop pixels (2d) or mm in K (3d)."""
    norm, modality = ck["norm"], ck["modality"]
    mean, std = np.asarray(norm["target_mean"], np.float32), np.asarray(norm["target_std"], np.float32)
    out = []
    for idx in _batches(np.arange(len(ds["rgb"])), batch_size, None):
        x = make_inputs(*_arrays(ds, idx, modality), modality, norm["input_mean"], norm["input_std"], device)
        out.append(model(x).float().cpu().numpy() * std + mean)
    k = 2 if ck["target"] == "2d" else 3
    return np.concatenate(out).reshape(len(ds["rgb"]), -1, k)


@torch.no_grad()
def latency_ms(model: torch.nn.Module, ck: dict, ds: dict, device: torch.device, runs: int) -> float:
    """Median wall time (ms) of one frame through the network, batch 1, after a warm-up."""
    x = make_inputs(*_arrays(ds, np.arange(1), ck["modality"]), ck["modality"], ck["norm"]["input_mean"],
                    ck["norm"]["input_std"], device)
    for _ in range(3):
        model(x)
    times = []
    for _ in range(runs):
        if device.type == "cuda":
            torch.cuda.synchronize()
        t = time.perf_counter()
        model(x)
        if device.type == "cuda":
            torch.cuda.synchronize()
        times.append(time.perf_counter() - t)
    return 1000.0 * float(np.median(times))


def _clean(m: dict) -> dict:
    return {k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in m.items()}


def evaluate(cfg: DictConfig, progress: bool = True) -> dict:
    ec = cfg.evaluate
    run_dir = Path(cfg.out_dir)
    device = resolve_device(cfg.train.device)
    model, ck = load_model(Path(ec.model) if ec.model else run_dir / "model.pt", device)
    ds = load_dataset(ec.dataset_dir)
    meta = ds["meta"]
    names, frames = meta["electrodes"], np.asarray(meta["frames"])
    if names != ck["electrodes"]:
        raise ArtifactError(f"{ec.dataset_dir}: electrodes {names} differ from the model's {ck['electrodes']}")
    pred = predict(model, ck, ds, device)
    target = ck["target"]
    b = meta["crop_box"]
    box = (b["u0"], b["v0"], b["width"], b["height"])
    generated = np.asarray(ds["targets_2d" if target == "2d" else "targets_3d"], dtype=float)
    res = {"run": run_dir.name, "arch": ck["arch"], "modality": ck["modality"], "target": target,
           "unit": "px" if target == "2d" else "mm", "test_frames": int(len(frames)),
           "generated": _clean(regression_metrics(pred, generated, names))}
    pred_img = from_crop(pred, box) if target == "2d" else pred  # image pixels, like the manual labels
    cols = ["u", "v"] if target == "2d" else ["x", "y", "z"]
    manual_path = Path(ec.manual)
    if manual_path.exists():
        manual = to_array(read_csv(manual_path, ["frame", "electrode", *cols]), frames, names, cols)
        res["manual"] = _clean(regression_metrics(pred_img, manual, names))
    else:
        log.warning("%s: no manual labels; only the generated ones are compared", manual_path)
    res["latency_ms"] = {str(device): latency_ms(model, ck, ds, device, int(ec.latency_runs))}
    if device.type != "cpu":
        res["latency_ms"]["cpu"] = latency_ms(model.cpu(), ck, ds, torch.device("cpu"), int(ec.latency_runs))
    res["device"] = str(device)
    res["torch_threads"] = torch.get_num_threads()
    recs = pd.DataFrame({"frame": np.repeat(frames, len(names)), "electrode": np.tile(names, len(frames))})
    for j, c in enumerate(cols):
        recs[c] = pred_img[..., j].ravel()
    write_parquet(run_dir / "predictions.parquet", recs)
    write_json(run_dir / "metrics.json", res)
    g, m = res["generated"], res.get("manual", {})
    log.info("%s: vs generated MAE %.2f %s, vs manual MAE %s, %.1f ms/frame on %s", run_dir.name, g["mae"], res["unit"],
             f"{m['mae']:.2f}" if m.get("mae") is not None else "-", res["latency_ms"][str(device)], device)
    return res


@hydra.main(version_base="1.3", config_path=CONF_PATH, config_name="config")
def main(cfg: DictConfig) -> None:
    run_stage("evaluate", evaluate, cfg)


if __name__ == "__main__":
    main()
