"""The runtime a stage runs a trained network under (``predict.runtime``, ``localize.runtime``; evaluate's
int8 runtimes): the choice of ``auto`` from the run's evaluation, and the training frames an int8 runtime
calibrates its ranges on."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from ..artifacts.dataset import read_dataset
from ..artifacts.layout import DatasetDir, RunDir
from ..artifacts.runs import read_metrics
from ..core.errors import ConfigError


def calibration_inputs(ck: dict, dataset_dir: str | Path, n: int) -> np.ndarray:
    """Up to ``n`` training frames, evenly spread, as the network's inputs: the int8 runtimes' ranges."""
    import torch

    from ..learn.data import planes
    from ..learn.inputs import make_inputs

    ds = read_dataset(dataset_dir)
    idx = np.unique(np.linspace(0, len(ds["rgb"]) - 1, min(n, len(ds["rgb"]))).round().astype(int))
    norm = ck["norm"]
    return make_inputs(*planes(ds, idx, ck["modality"]), ck["modality"], norm["input_mean"], norm["input_std"],
                       torch.device("cpu")).numpy()


def network_runtime(requested: str, model, ck: dict, model_path: str | Path, key: str,
                    calibration_dir: str | Path | None = None, calibration_frames: int = 16, frames: int | None = None
                    ) -> tuple[str, str, np.ndarray | None]:
    """The runtime a stage runs the network of ``model_path`` under, why, and the calibration inputs it needs
    (an int8 runtime's: :func:`calibration_inputs` of ``calibration_dir``, the run's training frames, as
    evaluate calibrates; else None). ``auto``: the choice of :func:`eegexp.learn.inference.choose_runtime`
    from the run's evaluation where it was measured on this machine (``metrics.json`` beside the model, its
    ``machine``), the int8 runtimes among those it may choose where the training frames are there, else
    from the fp32 runtimes timed now; fastest for ``frames`` frames where given (a runtime's setup, an int8
    calibration, weighed against them). ``torch_bf16`` asked for on a CPU without bf16 units runs, with a
    warning saying how much slower."""
    from ..learn.inference import choose_runtime, machine, measure_exact
    from ..learn.models import cpu_has_bf16
    from ..learn.settings import INT8_RUNTIMES, RUNTIMES

    log = logging.getLogger(f"eegexp.{key.split('.')[0]}")
    metrics_path = RunDir(Path(model_path).parent).metrics
    rows, where = None, ""
    if metrics_path.exists():
        m = read_metrics(metrics_path)
        if m.get("runtimes") and m.get("machine") == machine():
            rows, where = m["runtimes"], f"as evaluate measured on this machine ({metrics_path})"
    calibrated = calibration_dir is not None and DatasetDir(calibration_dir).meta.exists()
    runtime, why = requested, "asked for"
    if requested == "auto":
        if rows is None:
            rows, where = measure_exact(model, ck), "timed now: no evaluation of this run on this machine"
        runnable = tuple(r for r in RUNTIMES if calibrated or r not in INT8_RUNTIMES)
        runtime, why = choose_runtime(rows, runnable=runnable, frames=frames)
        log.info("%s=auto: %s (%s; %s)", key, runtime, why, where)
        why = f"{why}; {where}"
    elif requested == "torch_bf16" and not cpu_has_bf16():
        base = {r["runtime"]: r["latency_ms"] for r in rows or []}
        slower = f"{base['torch_bf16'] / base['torch']:.1f}x slower than fp32 here ({where})" \
            if {"torch", "torch_bf16"} <= base.keys() else "slower than fp32"
        log.warning("%s=torch_bf16: this CPU has no bf16 units, so bf16 is emulated: %s; %s=auto chooses for you",
                    key, slower, key)
    if runtime not in INT8_RUNTIMES:
        return runtime, why, None
    if not calibrated:
        raise ConfigError(f"{key}={runtime}: int8 needs the run's training frames to calibrate its ranges, and "
                          f"{calibration_dir} holds no dataset (its calibration_dataset_dir)")
    return runtime, why, calibration_inputs(ck, calibration_dir, calibration_frames)
