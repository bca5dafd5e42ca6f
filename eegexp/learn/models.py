"""The networks: timm models for the grid (any timm name works), local ImageNet weights, the
torch device, and a network rebuilt from a ``model.pt``."""

from __future__ import annotations

import warnings
from pathlib import Path

import timm
import torch

from ..core.errors import ConfigError
from .settings import ModelSettings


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


PRECISIONS = ("auto", "fp32", "bf16")


def cpu_has_bf16() -> bool:
    """Whether this CPU has bf16 arithmetic units (AVX-512 BF16 or AMX): there bf16 autocast
    halves a training step; elsewhere oneDNN emulates it and is slower than fp32."""
    cpu = getattr(torch, "cpu", None)
    checks = [getattr(cpu, n, None) for n in ("_is_avx512_bf16_supported", "_is_amx_tile_supported")]
    return any(bool(f()) for f in checks if callable(f))


def resolve_precision(name: str, device: torch.device) -> torch.dtype | None:
    """The autocast dtype for ``train.precision`` on ``device`` (None: plain fp32).

    ``auto``: on CUDA bf16 where the GPU supports it, else fp16 (with a gradient scaler); on a
    CPU bf16 where it has bf16 units, else fp32. ``bf16`` asks for it anywhere; ``fp32`` never
    autocasts. The loss is computed in fp32 in every case.
    """
    if name not in PRECISIONS:
        raise ConfigError(f"train.precision: {name!r} is not one of {', '.join(PRECISIONS)}")
    if name == "fp32":
        return None
    if name == "bf16":
        return torch.bfloat16
    if device.type == "cuda":
        return torch.bfloat16 if torch.cuda.is_bf16_supported() else torch.float16
    return torch.bfloat16 if device.type == "cpu" and cpu_has_bf16() else None


def precision_name(dtype: torch.dtype | None) -> str:
    return {None: "fp32", torch.bfloat16: "bf16", torch.float16: "fp16"}[dtype]


def weights_file(model: ModelSettings, weights_dir: str | None) -> str | None:
    """The local ImageNet weights of a model: ``model.pretrained_file``, else ``{weights_dir}/{name}.pth``."""
    if model.pretrained_file:
        return str(model.pretrained_file)
    if weights_dir:
        for ext in (".pth", ".safetensors", ".bin"):
            p = Path(weights_dir) / f"{model.name}{ext}"
            if p.is_file():
                return str(p)
        return str(Path(weights_dir) / f"{model.name}.pth")
    return None


def make_model(model: ModelSettings, in_chans: int, n_outputs: int, weights_dir: str | None = None) -> torch.nn.Module:
    """``timm.create_model`` with ImageNet weights from a local file when one is given and exists,
    else random initialization with one warning."""
    if not timm.is_model(model.name):
        raise ConfigError(f"model.name: {model.name!r} is not a timm model (timm.list_models() lists them)")
    file = weights_file(model, weights_dir)
    kwargs = dict(in_chans=in_chans, num_classes=n_outputs)
    if file and Path(file).is_file():
        # timm adapts the first convolution to 1 or 4 input channels
        return timm.create_model(model.name, pretrained=True, pretrained_cfg_overlay=dict(file=str(file)), **kwargs)
    reason = f"the weights file {file!r} does not exist" if file else "no model.pretrained_file or weights_dir given"
    warnings.warn(
        f"{model.name}: {reason}; starting from random weights. The paper's setting needs ImageNet "
        "weights (docs/workflow.md: 'Pretrained weights').", stacklevel=2,
    )
    return timm.create_model(model.name, pretrained=False, **kwargs)


def model_from_checkpoint(ck: dict, device: torch.device) -> torch.nn.Module:
    """The network of a ``model.pt`` mapping (:func:`eegexp.artifacts.runs.read_model`), in eval mode."""
    model = timm.create_model(ck["timm_name"], pretrained=False, in_chans=ck["in_chans"], num_classes=ck["n_outputs"])
    model.load_state_dict(ck["state_dict"])
    return model.to(device).eval()
