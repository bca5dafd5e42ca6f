"""Network inputs: the per-channel normalization that fits a modality, and normalized batches.

Color is normalized with the model's ImageNet statistics (0..1 scale), depth (mm) with the
training set's own; a missing depth (0) becomes 0 after normalization.
"""

from __future__ import annotations

import numpy as np
import torch

from .data import MODALITIES


def input_stats(model: torch.nn.Module, depth: np.ndarray, train_idx: np.ndarray, modality: str) -> tuple[list, list]:
    """Per-channel mean and std that fit the modality: the model's ImageNet statistics for color
    (on a 0..1 scale), the training set's own for depth (mm, valid pixels only)."""
    cfg = getattr(model, "pretrained_cfg", {}) or {}
    mean_c = list(cfg.get("mean", (0.485, 0.456, 0.406)))[:3]
    std_c = list(cfg.get("std", (0.229, 0.224, 0.225)))[:3]
    sample = np.asarray(depth[np.sort(train_idx[: min(len(train_idx), 500)])], dtype=np.float64)
    valid = sample[sample > 0]
    mean_d, std_d = (float(valid.mean()), float(valid.std()) or 1.0) if valid.size else (0.0, 1.0)
    stats = {"rgb": (mean_c, std_c), "depth": ([mean_d], [std_d])}
    planes = MODALITIES[modality]
    return sum((stats[p][0] for p in planes), []), sum((stats[p][1] for p in planes), [])


def make_inputs(rgb: np.ndarray, depth: np.ndarray, modality: str, mean: list, std: list, device: torch.device,
                channels_last: bool = False) -> torch.Tensor:
    """A normalized (B, C, h, w) float batch from uint8 color and uint16 depth, on ``device``.
    Missing depth (0) becomes 0 after normalization, the mean of the valid depths."""
    parts = []
    if "rgb" in MODALITIES[modality]:
        # a writable contiguous copy only where needed (memory-mapped datasets are read-only)
        parts.append(torch.from_numpy(np.require(rgb, requirements=["C", "W"])).to(device).permute(0, 3, 1, 2).float()
                     / 255.0)
    if "depth" in MODALITIES[modality]:
        d = torch.from_numpy(np.ascontiguousarray(depth).astype(np.float32)).to(device)[:, None]
        parts.append(d)
    x = torch.cat(parts, 1) if len(parts) > 1 else parts[0]
    m = torch.tensor(mean, device=device).view(1, -1, 1, 1)
    s = torch.tensor(std, device=device).view(1, -1, 1, 1)
    x = (x - m) / s
    if "depth" in MODALITIES[modality]:
        x[:, -1:][parts[-1] == 0] = 0.0
    return x.contiguous(memory_format=torch.channels_last) if channels_last else x
