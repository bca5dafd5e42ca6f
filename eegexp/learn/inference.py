"""Inference: a trained network on arrays of frames, in the targets' own units, and its latency."""

from __future__ import annotations

import time

import numpy as np
import torch

from .data import batches, planes
from .inputs import make_inputs


@torch.no_grad()
def predict_arrays(model: torch.nn.Module, ck: dict, ds: dict, device: torch.device, batch_size: int = 16) -> np.ndarray:
    """Predictions (F, N, k) in the targets' own units: crop pixels (2d) or mm in K (3d)."""
    norm, modality = ck["norm"], ck["modality"]
    mean, std = np.asarray(norm["target_mean"], np.float32), np.asarray(norm["target_std"], np.float32)
    out = []
    for idx in batches(np.arange(len(ds["rgb"])), batch_size, None):
        x = make_inputs(*planes(ds, idx, modality), modality, norm["input_mean"], norm["input_std"], device)
        out.append(model(x).float().cpu().numpy() * std + mean)
    return np.concatenate(out).reshape(len(ds["rgb"]), len(ck["electrodes"]), -1)


@torch.no_grad()
def latency_ms(model: torch.nn.Module, ck: dict, ds: dict, device: torch.device, runs: int) -> float:
    """Median wall time (ms) of one frame through the network, batch 1, after a warm-up."""
    x = make_inputs(*planes(ds, np.arange(1), ck["modality"]), ck["modality"], ck["norm"]["input_mean"],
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
