"""ONNX export of a network and ONNX Runtime as an inference runtime (evaluate, predict), with
its graph optimizations on; also used to check ONNX Runtime's outputs against PyTorch's."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import torch

from ..core.errors import ConfigError
from ..core.io import atomic_write_bytes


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


# Both int8 runtimes keep the network's first convolution in fp32: its input holds the standardized depth
# beside the colours, whose ranges one int8 scale cannot share; quantized, it cost a learn-scale 3D model
# (experiment=adapt's DenseNet121 RGBD, OpenVINO, 64 calibration frames) +13 % MAE, in fp32 +2 %; OpenVINO's
# DenseNet121 then runs in 29.2 ms, 26.8 with it quantized, 48.6 in fp32 (docs/benchmarks.md, AMD EPYC)


def int8_onnx(model: torch.nn.Module, x: torch.Tensor, calibration: np.ndarray, onnx: bytes | None = None) -> bytes:
    """The network quantized to int8 by ONNX Runtime's static quantization (QDQ: weights int8 per
    channel, activations uint8; the final Linear, the regression head, and the first convolution kept in
    fp32), its ranges calibrated on ``calibration`` (F, C, h, w): inputs of frames the model trained on,
    never the test frames. ``onnx``: the network already exported (:func:`onnx_bytes`), else exported here."""
    import tempfile

    import onnx as onnx_lib
    from onnxruntime.quantization import CalibrationDataReader, QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    class Frames(CalibrationDataReader):
        def __init__(self):
            self.it = iter(calibration[i : i + 1].astype(np.float32) for i in range(len(calibration)))

        def get_next(self):
            batch = next(self.it, None)
            return None if batch is None else {"input": batch}

    with tempfile.TemporaryDirectory() as d:
        fp32, pre, q = Path(d, "fp32.onnx"), Path(d, "pre.onnx"), Path(d, "int8.onnx")
        fp32.write_bytes(onnx if onnx is not None else onnx_bytes(model, x))
        quant_pre_process(str(fp32), str(pre))
        # the regression head (timm's final Linear: a Gemm) stays fp32: quantized, its outputs have 256
        # levels over their calibrated range, which cost a trained 2D model (experiment=learn) +51 % MAE
        # with 16 calibration frames; with the head in fp32 the change was -1.4 %, at the same latency
        nodes = onnx_lib.load(str(pre)).graph.node
        head = [n.name for n in nodes if n.op_type in ("Gemm", "MatMul")]
        first = [next(n.name for n in nodes if n.op_type == "Conv")]  # the input's convolution (above)
        quantize_static(str(pre), str(q), Frames(), quant_format=QuantFormat.QDQ, per_channel=True,
                        activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8, nodes_to_exclude=head + first)
        return q.read_bytes()


class OrtRunner:
    """A network under ONNX Runtime (CPU, all graph optimizations), called like the torch module:
    a (B, C, h, w) float tensor in, the outputs as a float tensor out. With ``calibration`` the
    network is quantized to int8 first (:func:`int8_onnx`; ``onnxruntime_int8``). ``onnx``: the network
    already exported, else exported here."""

    input_device = torch.device("cpu")

    def __init__(self, model: torch.nn.Module, x: torch.Tensor, threads: int | None = None,
                 calibration: np.ndarray | None = None, onnx: bytes | None = None):
        self.runtime = "onnxruntime" if calibration is None else "onnxruntime_int8"
        if calibration is not None:
            onnx = int8_onnx(model, x, calibration, onnx)
        elif onnx is None:
            onnx = onnx_bytes(model, x)
        self.session = _session(onnx, threads)

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        out = self.session.run(["output"], {"input": x.detach().cpu().numpy().astype(np.float32, copy=False)})[0]
        return torch.from_numpy(out)


def int8_openvino(model, calibration: np.ndarray):
    """An OpenVINO model quantized to int8 by NNCF's post-training quantization (weights int8 per channel,
    activations int8; the regression head's MatMul and the first convolution kept in fp32, as
    :func:`int8_onnx` keeps them, and for the same reasons), its ranges calibrated on ``calibration``
    (F, C, h, w): inputs of frames the model trained on, never the test frames. The activations' ranges
    are their minimum and maximum over those frames: NNCF's default, a quantile of them, clips the large
    activations a regression of positions needs (a learn-scale DenseNet121's MAE +2.1 % in 3D and +1.5 %
    in 2D with it, -1.9 % and +0.0 % with the full range; docs/benchmarks.md)."""
    try:
        import nncf
    except ImportError:
        raise ConfigError("runtime openvino_int8: NNCF is not installed (pip install -e '.[openvino]'), or leave it "
                          "out of evaluate.runtimes / predict.runtime") from None
    import contextlib
    import logging
    import sys

    from nncf.quantization.advanced_parameters import AdvancedQuantizationParameters
    from nncf.quantization.range_estimator import RangeEstimatorParametersSet

    nncf.set_log_level(logging.WARNING)  # not its INFO lines on what it leaves out
    frames = [calibration[i : i + 1].astype(np.float32) for i in range(len(calibration))]
    with contextlib.redirect_stdout(sys.stderr):  # its progress bars where progress goes, not in a stage's output
        first = next(op.get_friendly_name() for op in model.get_ordered_ops() if op.get_type_name() == "Convolution")
        full_range = AdvancedQuantizationParameters(activations_range_estimator_params=RangeEstimatorParametersSet.MINMAX)
        return nncf.quantize(model, nncf.Dataset(frames), subset_size=len(frames), target_device=nncf.TargetDevice.CPU,
                             ignored_scope=nncf.IgnoredScope(types=["MatMul"], names=[first]),
                             advanced_parameters=full_range)


class OpenVinoRunner:
    """The exported network under OpenVINO's CPU plugin (``openvino``; pip install -e '.[openvino]'),
    called like the torch module. Compiled once per input shape (static shapes run faster than the
    dynamic export), for latency (``PERFORMANCE_HINT=LATENCY``), at the plugin's default inference
    precision: bf16 on a CPU with AMX or AVX-512 BF16, else fp32. With ``calibration`` the network is
    quantized to int8 first (:func:`int8_openvino`; ``openvino_int8``). The MAE change each makes is
    measured beside the others (``evaluate.runtimes``)."""

    input_device = torch.device("cpu")

    def __init__(self, model: torch.nn.Module, x: torch.Tensor, threads: int | None = None, onnx: bytes | None = None,
                 calibration: np.ndarray | None = None):
        self.runtime = "openvino" if calibration is None else "openvino_int8"
        try:
            import openvino as ov
        except ImportError:
            raise ConfigError(f"runtime {self.runtime}: OpenVINO is not installed (pip install -e '.[openvino]'), or "
                              "leave it out of evaluate.runtimes / predict.runtime") from None
        import tempfile

        self.core = ov.Core()
        with tempfile.TemporaryDirectory() as d:
            path = Path(d, "model.onnx")
            path.write_bytes(onnx if onnx is not None else onnx_bytes(model, x))
            self.model = self.core.read_model(str(path))
        if calibration is not None:
            self.model = int8_openvino(self.model, calibration)
        self.config = {"PERFORMANCE_HINT": "LATENCY", "INFERENCE_NUM_THREADS": int(threads or torch.get_num_threads())}
        self.compiled: dict[tuple[int, ...], object] = {}

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        shape = tuple(x.shape)
        if shape not in self.compiled:
            m = self.model.clone()
            m.reshape({m.input(0).get_any_name(): list(shape)})
            self.compiled[shape] = self.core.compile_model(m, "CPU", self.config)
        c = self.compiled[shape]
        out = c(x.detach().cpu().numpy().astype(np.float32, copy=False))[c.output(0)]
        return torch.from_numpy(np.asarray(out, dtype=np.float32))
