"""ONNX export of a network and ONNX Runtime's outputs, to check it against PyTorch."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import torch

from ..io import atomic_write_bytes


def export_onnx(model: torch.nn.Module, x: torch.Tensor, path: Path) -> Path:
    """The network as ONNX (opset 17, dynamic batch), written atomically."""
    buf = io.BytesIO()
    torch.onnx.export(model.cpu().eval(), (x.cpu(),), buf, input_names=["input"], output_names=["output"],
                      dynamic_axes={"input": {0: "batch"}, "output": {0: "batch"}}, opset_version=17, dynamo=False)
    atomic_write_bytes(path, buf.getvalue())
    return path


def onnx_outputs(path: Path, x: np.ndarray) -> np.ndarray:
    import onnxruntime as ort  # optional: pip install -e '.[onnx]'

    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    return sess.run(["output"], {"input": x.astype(np.float32)})[0]
