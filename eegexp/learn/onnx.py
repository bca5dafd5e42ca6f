"""ONNX export of a network and ONNX Runtime as an inference runtime (evaluate, predict), with
its graph optimizations on; also used to check ONNX Runtime's outputs against PyTorch's."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import torch

from ..io import atomic_write_bytes


def onnx_bytes(model: torch.nn.Module, x: torch.Tensor) -> bytes:
    """The network as ONNX (opset 17), batch and image size dynamic, from an example input ``x``."""
    buf = io.BytesIO()
    torch.onnx.export(model.cpu().eval(), (x.cpu(),), buf, input_names=["input"], output_names=["output"],
                      dynamic_axes={"input": {0: "batch", 2: "height", 3: "width"}, "output": {0: "batch"}},
                      opset_version=17, dynamo=False)
    return buf.getvalue()


def export_onnx(model: torch.nn.Module, x: torch.Tensor, path: Path) -> Path:
    """The network as an .onnx file, written atomically."""
    atomic_write_bytes(path, onnx_bytes(model, x))
    return path


def _session(model_or_path, threads: int | None = None):
    import onnxruntime as ort  # in the test extra; pip install -e '.[onnx]'

    so = ort.SessionOptions()
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    so.intra_op_num_threads = int(threads or torch.get_num_threads())
    return ort.InferenceSession(model_or_path, so, providers=["CPUExecutionProvider"])


def onnx_outputs(path: Path, x: np.ndarray) -> np.ndarray:
    return _session(str(path)).run(["output"], {"input": x.astype(np.float32)})[0]


class OrtRunner:
    """A network under ONNX Runtime (CPU, all graph optimizations), called like the torch module:
    a (B, C, h, w) float tensor in, the outputs as a float tensor out."""

    runtime = "onnxruntime"

    def __init__(self, model: torch.nn.Module, x: torch.Tensor, threads: int | None = None):
        self.session = _session(onnx_bytes(model, x), threads)

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        out = self.session.run(["output"], {"input": x.detach().cpu().numpy().astype(np.float32, copy=False)})[0]
        return torch.from_numpy(out)
