"""Inference: a trained network on arrays of frames, in the targets' own units, and its latency,
under a runtime: PyTorch, PyTorch with bf16 autocast and channels_last, ONNX Runtime (fp32 or static
int8), or OpenVINO (its default precision, or int8 by NNCF; optional)."""

from __future__ import annotations

import copy
import time

import numpy as np
import torch

from .data import batches, in_chans, planes
from .inputs import make_inputs
from .settings import INT8_RUNTIMES, RUNTIMES

ONNX_RUNTIMES = ("onnxruntime", "onnxruntime_int8", "openvino", "openvino_int8")  # they run the ONNX export
PAPER_INPUT = (254, 270)  # the paper's crop, h x w (px): where latencies are compared with its 34 ms


class TorchRunner:
    """The torch module itself (``torch``), or with bf16 autocast and channels_last (``torch_bf16``,
    on a copy: the caller's module keeps its memory format). ``input_device``: where inputs go."""

    def __init__(self, model: torch.nn.Module, device: torch.device, bf16: bool = False):
        self.input_device, self.bf16 = device, bf16
        self.runtime = "torch_bf16" if bf16 else "torch"
        self.model = copy.deepcopy(model).to(memory_format=torch.channels_last).eval() if bf16 else model.eval()

    @torch.no_grad()
    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        if self.bf16:
            x = x.contiguous(memory_format=torch.channels_last)
        with torch.autocast(self.input_device.type, dtype=torch.bfloat16, enabled=self.bf16):
            return self.model(x).float()


def make_runner(model: torch.nn.Module, runtime: str, device: torch.device, example: torch.Tensor,
                calibration: np.ndarray | None = None, onnx: bytes | None = None):
    """A callable (B, C, h, w) -> outputs for ``runtime`` (one of :data:`RUNTIMES`); ONNX Runtime
    and OpenVINO run on the CPU from the network exported with ``example``'s channels (any batch and size);
    the int8 ones (:data:`INT8_RUNTIMES`) need ``calibration`` inputs (F, C, h, w) of training frames.
    ``onnx``: that export made already (``learn.onnx.onnx_bytes``), so several runtimes share one."""
    if runtime in INT8_RUNTIMES and calibration is None:
        raise ValueError(f"{runtime} needs calibration inputs (training frames)")
    if runtime == "torch":
        return TorchRunner(model, device)
    if runtime == "torch_bf16":
        return TorchRunner(model, device, bf16=True)
    if runtime in ("onnxruntime", "onnxruntime_int8"):
        from .onnx import OrtRunner

        return OrtRunner(model, example, calibration=calibration if runtime == "onnxruntime_int8" else None, onnx=onnx)
    if runtime in ("openvino", "openvino_int8"):
        from .onnx import OpenVinoRunner

        return OpenVinoRunner(model, example, onnx=onnx, calibration=calibration if runtime == "openvino_int8" else None)
    raise ValueError(f"unknown runtime {runtime!r} (one of {', '.join(RUNTIMES)})")


def example_input(ck: dict, size: tuple[int, int] | None = None, device: torch.device | None = None) -> torch.Tensor:
    """A batch of one random input of the model's channels, at ``size`` (h, w; default its own)."""
    h, w = size or tuple(ck["input_size"])
    g = torch.Generator().manual_seed(0)
    return torch.randn(1, in_chans(ck["modality"]), h, w, generator=g).to(device or torch.device("cpu"))


@torch.no_grad()
def predict_arrays(model, ck: dict, ds: dict, device: torch.device, batch_size: int = 16) -> np.ndarray:
    """Predictions (F, N, k) in the targets' own units: crop pixels (2d) or mm in K (3d). ``model``:
    the torch module or a runner of :func:`make_runner` (its inputs are made on its ``input_device``)."""
    norm, modality = ck["norm"], ck["modality"]
    mean, std = np.asarray(norm["target_mean"], np.float32), np.asarray(norm["target_std"], np.float32)
    device = getattr(model, "input_device", device)  # a runner knows (ONNX Runtime: the CPU)
    out = []
    for idx in batches(np.arange(len(ds["rgb"])), batch_size, None):
        x = make_inputs(*planes(ds, idx, modality), modality, norm["input_mean"], norm["input_std"], device)
        out.append(model(x).float().cpu().numpy() * std + mean)
    return np.concatenate(out).reshape(len(ds["rgb"]), len(ck["electrodes"]), -1)


@torch.no_grad()
def latency_ms(model, ck: dict, ds: dict | None, device: torch.device, runs: int,
               size: tuple[int, int] | None = None) -> float:
    """Median wall time (ms) of one frame through the network, batch 1, after a warm-up: a frame of
    ``ds``, or (``size``, h x w) a random input of that size, e.g. :data:`PAPER_INPUT`."""
    device = getattr(model, "input_device", device)
    if size is not None or ds is None:
        x = example_input(ck, size, device)
    else:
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


# ``runtime: auto``: the fastest runtime whose MAE exceeds fp32's by at most this fraction of it (evaluate's
# measurement; a runtime that is more accurate on the test frames is as good)
AUTO_MAE_BOUND = 0.02
EXACT_RUNTIMES = ("torch", "onnxruntime", "openvino")  # fp32 throughout: the network's outputs, to rounding


def machine() -> str:
    """This machine as far as the runtimes' speed goes: torch's CPU kernel level (AVX2, AVX512, ...) and its
    cores. Evaluate records it beside its measurements; ``auto`` trusts them only on the same."""
    import os

    return f"{torch.backends.cpu.get_cpu_capability()}, {os.cpu_count()} cores"


def installed(runtime: str) -> bool:
    """Whether ``runtime``'s package is installed (OpenVINO is optional)."""
    import importlib.util

    packages = {"onnxruntime": ["onnxruntime"], "onnxruntime_int8": ["onnxruntime"], "openvino": ["openvino"],
                "openvino_int8": ["openvino", "nncf"]}.get(runtime, [])
    return all(importlib.util.find_spec(p) is not None for p in packages)


def choose_runtime(measured: list[dict], bound: float = AUTO_MAE_BOUND,
                   runnable: tuple[str, ...] = RUNTIMES, frames: int | None = None) -> tuple[str, str]:
    """The runtime ``auto`` runs, and why: of ``measured`` (rows of runtime, latency_ms and, where known, mae
    and setup_s; torch's among them), the fastest of the ``runnable`` ones (the int8 ones only where the
    training frames they calibrate on are there) that is faster than torch (fp32) and whose MAE is at most
    ``bound`` (a fraction) above torch's (a row without an MAE only where its runtime is exact, fp32); torch
    where none is. With ``frames``, fastest for that many frames: its setup (an export, an int8 calibration)
    and ``frames`` times its latency, so a calibration of seconds does not pay off on a few frames."""
    base = next((r for r in measured if r["runtime"] == "torch"), None)
    if base is None:
        return "torch", "no measurement of torch (fp32) to compare with"

    def accurate(r: dict) -> bool:
        if r.get("mae") is None or base.get("mae") is None:
            return r["runtime"] in EXACT_RUNTIMES
        return r["mae"] - base["mae"] <= bound * abs(base["mae"])

    def cost(r: dict) -> float:  # seconds for the frames (without frames: a frame's latency)
        return float(r.get("setup_s") or 0.0) + frames * r["latency_ms"] / 1000 if frames else r["latency_ms"]

    fit = [r for r in measured if r["runtime"] in runnable and r["latency_ms"] < base["latency_ms"]
           and cost(r) < cost(base) and accurate(r) and installed(r["runtime"])]
    if not fit:
        return "torch", (f"no runtime faster than torch ({base['latency_ms']:.1f} ms"
                         + (f" a frame, for {frames} frames" if frames else "") + f") within {bound:.0%} of its MAE")
    best = min(fit, key=cost)
    change = f", MAE {best['mae'] - base['mae']:+.3g}" if best.get("mae") is not None and base.get("mae") is not None else ""
    setup = f" after {best['setup_s']:.1f} s of setup" if frames and best.get("setup_s") else ""
    return best["runtime"], (f"{best['latency_ms']:.1f} ms a frame{setup} against torch's {base['latency_ms']:.1f} ms"
                             f"{change}; the fastest of {', '.join(r['runtime'] for r in measured)}"
                             + (f" for {frames} frames" if frames else "") + f" within {bound:.0%} of torch's MAE")


def measure_exact(model: torch.nn.Module, ck: dict, runs: int = 5) -> list[dict]:
    """Batch-1 latency (ms, the CPU, the model's own input) of each installed fp32 runtime: what ``auto``
    chooses from where no evaluation of the run was measured on this machine."""
    cpu = torch.device("cpu")
    example = example_input(ck)
    onnx = None
    rows = []
    for rt in EXACT_RUNTIMES:
        if not installed(rt):
            continue
        if rt != "torch" and onnx is None:
            from .onnx import onnx_bytes

            onnx = onnx_bytes(model, example)
        runner = make_runner(model, rt, cpu, example, onnx=onnx)
        rows.append({"runtime": rt, "latency_ms": latency_ms(runner, ck, None, cpu, runs)})
    return rows
