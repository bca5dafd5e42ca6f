"""The learning library (eegexp/learn/): crops, the timm models, local weights."""


import numpy as np
import pandas as pd
import pytest
import torch

from eegexp.learn.data import crop_box, from_crop, in_chans, to_crop
from eegexp.learn.inputs import make_inputs
from eegexp.learn.models import make_model
from eegexp.learn.settings import ModelSettings


def test_crop_round_trip_lands_on_the_label(rng):
    labels = pd.DataFrame({"u": rng.uniform(100, 300, 50), "v": rng.uniform(80, 260, 50)})
    box = crop_box(labels, margin_px=12, image_shape=(424, 512))
    u0, v0, w, h = box
    uv = labels[["u", "v"]].to_numpy()
    inside = to_crop(uv, box)
    assert inside.min() >= 12 - 1 and (inside[:, 0].max() < w - 11) and (inside[:, 1].max() < h - 11)
    np.testing.assert_allclose(from_crop(inside, box), uv)
    # the margin is clipped at the image border
    edge = pd.DataFrame({"u": [2.0, 500.0], "v": [3.0, 420.0]})
    assert crop_box(edge, 20, (424, 512)) == (0, 0, 512, 424)


@pytest.mark.parametrize("modality", ["rgb", "d", "rgbd"])
@pytest.mark.parametrize("target", ["2d", "3d"])
@pytest.mark.parametrize("name", ["densenet121", "seresnext50_32x4d"])
def test_model_output_shapes(modality, target, name, recwarn):

    dims = 2 if target == "2d" else 3
    model = make_model(ModelSettings(name=name), in_chans(modality), 8 * dims)
    assert any("random weights" in str(w.message) for w in recwarn)
    rgb = np.random.default_rng(0).integers(0, 255, (2, 64, 72, 3), dtype=np.uint8)
    depth = np.full((2, 64, 72), 900, np.uint16)
    depth[:, :5] = 0
    x = make_inputs(rgb if modality != "d" else None, depth if modality != "rgb" else None, modality,
                    [0.5] * in_chans(modality), [0.2] * in_chans(modality), torch.device("cpu"))
    assert x.shape == (2, in_chans(modality), 64, 72)
    if modality != "rgb":
        assert torch.all(x[:, -1, :5] == 0)  # missing depth: the normalized mean
    model.eval()
    with torch.no_grad():
        assert model(x).shape == (2, 8 * dims)


def test_local_imagenet_weights_load_and_adapt_the_first_conv(tmp_path):
    import timm

    ref = timm.create_model("densenet121", pretrained=False)
    torch.save(ref.state_dict(), tmp_path / "densenet121.pth")
    cfg = ModelSettings(name="densenet121")
    m = make_model(cfg, 4, 24, weights_dir=str(tmp_path))
    assert m.features.conv0.weight.shape[1] == 4
    w = ref.features.denseblock1.denselayer1.conv1.weight
    assert torch.equal(m.features.denseblock1.denselayer1.conv1.weight, w)


def test_missing_weights_file_warns_and_a_wrong_model_name_fails(tmp_path):

    from eegexp.core.errors import ConfigError

    with pytest.warns(UserWarning, match="does not exist"):
        make_model(ModelSettings(name="densenet121", pretrained_file=str(tmp_path / "no.pth")), 4, 24)
    with pytest.raises(ConfigError, match="model.name"):
        make_model(ModelSettings(name="no_such_net_42"), 3, 16)


def test_auto_runtime_is_the_fastest_within_the_mae_bound_and_never_slower_than_fp32(monkeypatch):
    """``runtime: auto`` (predict, localize): of evaluate's measurements, the fastest runtime that is faster
    than torch (fp32) and whose MAE is at most 2 % above its (lower is as good); int8 beyond the bound and bf16 slower than fp32 (a CPU
    without bf16 units) are passed over; a runtime not installed is never chosen; without torch's row, torch."""
    from eegexp.learn import inference
    from eegexp.learn.inference import choose_runtime

    rows = [{"runtime": "torch", "latency_ms": 160.0, "mae": 10.0},
            {"runtime": "torch_bf16", "latency_ms": 720.0, "mae": 10.05},
            {"runtime": "onnxruntime", "latency_ms": 88.0, "mae": 10.0},
            {"runtime": "onnxruntime_int8", "latency_ms": 40.0, "mae": 10.5},  # 5 % worse
            {"runtime": "openvino", "latency_ms": 74.0, "mae": 10.1}]        # 1 % worse
    rt, why = choose_runtime(rows)
    assert rt == "openvino" and "74.0 ms a frame against torch's 160.0 ms" in why and "MAE +0.1" in why
    assert choose_runtime(rows, bound=0.0)[0] == "onnxruntime"
    # int8 needs training frames to calibrate: chosen only where the caller can give them
    assert choose_runtime(rows, bound=0.05)[0] == "onnxruntime_int8"
    assert choose_runtime(rows, bound=0.05, runnable=("torch", "torch_bf16", "onnxruntime", "openvino"))[0] == "openvino"
    assert choose_runtime([rows[0], rows[1]])[0] == "torch"  # bf16, emulated, is 4.5x slower: never chosen
    assert choose_runtime(rows[1:]) == ("torch", "no measurement of torch (fp32) to compare with")
    # timed without labels (no MAE): only the fp32 runtimes, whose outputs are torch's to rounding
    timed = [{"runtime": "torch", "latency_ms": 160.0}, {"runtime": "onnxruntime_int8", "latency_ms": 40.0},
             {"runtime": "onnxruntime", "latency_ms": 90.0}]
    assert choose_runtime(timed)[0] == "onnxruntime"
    # more accurate than fp32 on the test frames, by more than the bound: as good
    better = [*rows[:4], {"runtime": "openvino_int8", "latency_ms": 30.0, "mae": 9.7}]
    assert choose_runtime(better)[0] == "openvino_int8"
    # for a few frames, an int8 calibration of seconds does not pay off; for many it does
    setup = [{**r, "setup_s": {"onnxruntime": 1.0, "openvino_int8": 20.0}.get(r["runtime"], 0.0)} for r in better]
    # 1 s + 20 x 88 ms = 2.8 s, against 20 s + 20 x 30 ms for int8 and torch's 20 x 160 ms = 3.2 s
    assert choose_runtime(setup, frames=20)[0] == "onnxruntime"
    rt, why = choose_runtime(setup, frames=1000)
    assert rt == "openvino_int8" and "after 20.0 s of setup" in why and "for 1000 frames" in why
    assert choose_runtime([setup[0], {**setup[2], "setup_s": 100.0}], frames=10)[0] == "torch"
    monkeypatch.setattr(inference, "installed", lambda rt: rt != "openvino")
    assert choose_runtime(rows)[0] == "onnxruntime"


def test_both_int8_runtimes_keep_the_first_convolution_and_the_head_in_fp32():
    """The input's convolution (standardized depth beside the colours: ranges one int8 scale cannot share)
    and the regression head stay fp32; the convolution after them is quantized."""
    import onnx
    import openvino as ov

    from eegexp.learn.onnx import int8_onnx, int8_openvino, onnx_bytes

    torch.manual_seed(0)
    model = torch.nn.Sequential(torch.nn.Conv2d(4, 8, 3), torch.nn.ReLU(), torch.nn.Conv2d(8, 8, 3), torch.nn.ReLU(),
                                torch.nn.AdaptiveAvgPool2d(1), torch.nn.Flatten(), torch.nn.Linear(8, 6)).eval()
    calib = np.random.default_rng(0).standard_normal((8, 4, 16, 16)).astype(np.float32)
    x = torch.from_numpy(calib[:1])

    graph = onnx.load_from_string(int8_onnx(model, x, calib)).graph
    made_by = {o: n.op_type for n in graph.node for o in n.output}
    convs = [n for n in graph.node if n.op_type == "Conv"]
    fed = [{made_by.get(i) for i in c.input[:2]} for c in convs]
    assert "DequantizeLinear" not in fed[0] and fed[1] == {"DequantizeLinear"}, fed
    assert [made_by.get(n.input[1]) for n in graph.node if n.op_type == "Gemm"] == [None]  # its weights as they were

    q = int8_openvino(ov.Core().read_model(onnx_bytes(model, x), b""), calib)
    convs = [op for op in q.get_ordered_ops() if op.get_type_name() == "Convolution"]
    fed = [op.input_value(0).get_node().get_type_name() for op in convs]
    assert fed[0] != "FakeQuantize" and fed[1] == "FakeQuantize", fed
