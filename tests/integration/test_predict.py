"""Predict (and ONNX) on new frames against the evaluate stage."""


import re

import numpy as np
import pandas as pd
import pytest
import torch

from eegexp.artifacts.capture import read_camera
from eegexp.artifacts.dataset import read_dataset as load_dataset
from eegexp.learn.inputs import make_inputs

RUNTIMES = "[torch,torch_bf16,onnxruntime,onnxruntime_int8,openvino,openvino_int8]"
CALIBRATION = "evaluate.calibration_frames=6"  # the int8 runtimes' ranges, in evaluate and predict alike


def check_runtimes(run):
    """Every runtime on the CPU at the paper's crop; ONNX Runtime (fp32) gives torch's numbers, bf16,
    int8 and OpenVINO nearly."""
    import json

    rts = {x["runtime"]: x for x in json.loads((run / "metrics.json").read_text())["runtimes"]}
    assert list(rts) == ["torch", "torch_bf16", "onnxruntime", "onnxruntime_int8", "openvino", "openvino_int8"]
    for x in rts.values():
        assert x["input"] == "4x254x270" and x["device"] == "cpu" and x["latency_ms"] > 0 and x["setup_s"] >= 0
        assert x["speedup_vs_torch"] == pytest.approx(rts["torch"]["latency_ms"] / x["latency_ms"])
    assert rts["openvino_int8"]["setup_s"] > rts["openvino"]["setup_s"]  # calibrated
    assert rts["torch"]["mae_delta"] == 0.0 and abs(rts["onnxruntime"]["mae_delta"]) < 1e-4 * rts["torch"]["mae"]
    assert abs(rts["torch_bf16"]["mae_delta"]) < 0.05 * rts["torch"]["mae"]
    # int8, its ranges from 6 training frames: a small change (measured here: +0.1 % of the MAE)
    assert abs(rts["onnxruntime_int8"]["mae_delta"]) < 0.02 * rts["torch"]["mae"]
    # OpenVINO at its default precision (bf16 on this CPU): as close as torch's bf16
    assert abs(rts["openvino"]["mae_delta"]) < 0.05 * rts["torch"]["mae"]
    # OpenVINO int8 by NNCF, calibrated on the same frames
    assert abs(rts["openvino_int8"]["mae_delta"]) < 0.05 * rts["torch"]["mae"]


def check_auto(compose, predict, base, run, model_pt, cap, tmp_path, capsys, caplog, monkeypatch):
    """``predict.runtime=auto`` beside the run evaluated under every runtime (its metrics.json, measured on this
    machine): the fastest runtime faster than torch, its MAE at most 2 % above torch's, named with why in predict's line;
    with the measurement from another machine, the fp32 runtimes timed now instead."""
    import json
    import os

    from eegexp.learn.inference import machine

    os.link(model_pt, run / "model.pt")
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["machine"] == machine()
    rows = metrics["runtimes"]
    torch_row = next(r for r in rows if r["runtime"] == "torch")
    # the int8 runtimes among them: the run's training frames are there to calibrate on, as evaluate did
    # fastest for the session's frames: each runtime's setup (the export, an int8 calibration) and its latency
    n = len(pd.read_csv(cap / "frames.csv"))

    def cost(r):
        return r["setup_s"] + n * r["latency_ms"] / 1000

    fit = [r for r in rows if r["latency_ms"] < torch_row["latency_ms"] and cost(r) < cost(torch_row)
           and r["mae_delta"] <= 0.02 * torch_row["mae"]]
    expect = min(fit, key=cost)["runtime"] if fit else "torch"
    capsys.readouterr()
    predict(compose(base + [f"predict.model={run / 'model.pt'}", f"predict.input={cap}", "predict.runtime=auto",
                            CALIBRATION, f"predict.out={tmp_path / 'auto.csv'}"]), progress=False)
    line = capsys.readouterr().out.splitlines()[0]
    assert f"ms/frame at batch 1 with {expect} (" in line and "as evaluate measured on this machine" in line, line
    assert re.search(r": \d+\.\d frames/s in batches, \d+\.\d ms/frame at batch 1", line), line
    (run / "metrics.json").write_text(json.dumps({**metrics, "machine": "another machine"}))
    predict(compose(base + [f"predict.model={run / 'model.pt'}", f"predict.input={cap}", "predict.runtime=auto",
                            CALIBRATION, f"predict.out={tmp_path / 'auto.csv'}"]), progress=False)
    line = capsys.readouterr().out.splitlines()[0]
    assert "timed now: no evaluation of this run on this machine" in line, line
    assert any(f"with {rt} (" in line for rt in ("torch", "onnxruntime", "openvino")), line
    (run / "metrics.json").write_text(json.dumps(metrics))
    # bf16 asked for on a CPU without bf16 units: it runs, with a warning of how much slower evaluate found it
    import logging

    from eegexp.learn import models
    from eegexp.stages.runtime import network_runtime

    monkeypatch.setattr(models, "cpu_has_bf16", lambda: False)
    rts = {r["runtime"]: r["latency_ms"] for r in rows}
    with caplog.at_level(logging.WARNING, logger="eegexp.predict"):
        assert network_runtime("torch_bf16", None, {}, run / "model.pt", "predict.runtime") == \
            ("torch_bf16", "asked for", None)
    assert f"bf16 is emulated: {rts['torch_bf16'] / rts['torch']:.1f}x slower than fp32 here" in caplog.text
    # int8 asked for where the training frames it calibrates on are not: one line naming the folder
    from eegexp.core.errors import ConfigError

    with pytest.raises(ConfigError, match=r"^predict.runtime=openvino_int8: int8 needs the run's training frames to "
                                          r"calibrate its ranges, and .*nowhere holds no dataset"):
        network_runtime("openvino_int8", None, {}, run / "model.pt", "predict.runtime", tmp_path / "nowhere")


def test_predict_on_new_frames_matches_evaluate_and_onnx(trained_study, tmp_path, capsys, caplog, monkeypatch):
    """``eegexp predict`` preprocesses a frame exactly as the dataset did: on the test session its
    positions equal the evaluate stage's; a PNG input gives the same; ONNX Runtime agrees. The
    models are the shared study's DenseNet121 RGBD runs, evaluated here under every runtime."""
    from eegexp.config.composition import compose
    from eegexp.core.errors import ArtifactError, ConfigError
    from eegexp.learn.onnx import export_onnx, onnx_outputs
    from eegexp.stages.evaluate import evaluate
    from eegexp.stages.predict import predict

    r, base = trained_study
    cap = r / "capture" / "test"
    for target in ("3d", "2d"):
        run, model_pt = tmp_path / f"run{target}", r / "runs" / f"densenet121-rgbd-{target}" / "model.pt"
        evaluate(compose(base + ["modality=rgbd", f"target={target}", f"out_dir={run}", f"evaluate.model={model_pt}",
                                 f"evaluate.dataset_dir={r / 'dataset' / 'test'}",
                                 f"evaluate.manual={tmp_path / 'none.csv'}", "evaluate.latency_runs=1",
                                 # every runtime once (3D); the 2D run needs torch's numbers only
                                 "evaluate.runtimes=" + (RUNTIMES if target == "3d" else "[torch]"),
                                 CALIBRATION]), progress=False)
        ev = pd.read_parquet(run / "predictions.parquet")
        if target == "3d":
            check_runtimes(run)
            check_auto(compose, predict, base, run, model_pt, cap, tmp_path, capsys, caplog, monkeypatch)
        out = predict(compose(base + [f"predict.model={model_pt}", f"predict.input={cap}",
                                      f"predict.out={tmp_path / target / 'p.csv'}"]), progress=False)
        ort = predict(compose(base + [f"predict.model={model_pt}", f"predict.input={cap}", "predict.runtime=onnxruntime",
                                      f"predict.out={tmp_path / target / 'ort.csv'}"]), progress=False)
        a, b = pd.read_csv(ort), pd.read_csv(out)  # the same under ONNX Runtime
        pd.testing.assert_frame_equal(a[["frame", "electrode", "u", "v"]], b[["frame", "electrode", "u", "v"]], atol=1e-3)
        # a 2D model's 3D point is the depth at its rounded pixel: a pixel on a .5 may round either way
        same_px = (np.rint(a[["u", "v"]].to_numpy()) == np.rint(b[["u", "v"]].to_numpy())).all(1)
        assert same_px.mean() > 0.9
        pd.testing.assert_frame_equal(a[same_px], b[same_px], atol=1e-3)
        got = pd.read_csv(out).merge(ev, on=["frame", "electrode"], suffixes=("", "_ev"))
        assert len(got) == 5 * (8 + 3)  # the electrodes and the fiducials the networks learned too
        cols = ["x", "y", "z"] if target == "3d" else ["u", "v"]
        for c in cols:
            np.testing.assert_allclose(got[c], got[f"{c}_ev"], atol=1e-3)
        cam = read_camera(cap / "camera.json").depth
        if target == "3d":  # the pixel of a 3D prediction is its projection
            np.testing.assert_allclose(got[["u", "v"]], cam.project(got[["x", "y", "z"]].to_numpy()), atol=1e-6)
        else:  # the 3D point of a 2D prediction lies on the pixel's ray
            ok = got["z"].notna()
            assert ok.mean() > 0.5
            np.testing.assert_allclose(cam.project(got.loc[ok, ["x", "y", "z"]].to_numpy()),
                                       got.loc[ok, ["u", "v"]].to_numpy(), atol=1e-3)
    # a single color PNG (its depth PNG and ../camera.json found beside it) gives the same numbers
    one = predict(compose(base + [f"predict.model={model_pt}", f"predict.input={cap / 'frames' / '000002_color.png'}",
                                  f"predict.out={tmp_path / 'one.csv'}"]), progress=False)
    a = pd.read_csv(one)
    b = pd.read_csv(tmp_path / "2d" / "p.csv")
    pd.testing.assert_frame_equal(a, b[b.frame == 2].reset_index(drop=True))
    # frames from a camera (here the replay device, which plays the test session back) give the same too
    cam = predict(compose(base + ["rig=replay", f"replay_dir={r / 'capture'}", "session=test", "predict.input=camera",
                                  "predict.n_frames=2", f"predict.model={model_pt}",
                                  f"predict.out={tmp_path / 'cam.csv'}"]), progress=False)
    # (a batch of 2 against one of 5: the same to float rounding)
    pd.testing.assert_frame_equal(pd.read_csv(cam), b[b.frame < 2].reset_index(drop=True), atol=1e-3)
    # ONNX: the exported network gives PyTorch's outputs
    model_ck = torch.load(model_pt, weights_only=True)
    from eegexp.artifacts.runs import read_model
    from eegexp.learn.models import model_from_checkpoint

    ck = read_model(model_pt)
    model = model_from_checkpoint(ck, torch.device("cpu"))
    ds = load_dataset(r / "dataset" / "test")
    x = make_inputs(np.asarray(ds["rgb"]), np.asarray(ds["depth"]), "rgbd", ck["norm"]["input_mean"],
                    ck["norm"]["input_std"], torch.device("cpu"))
    path = export_onnx(model, x[:1], tmp_path / "m.onnx")
    with torch.no_grad():
        ref = model(x).numpy()
    np.testing.assert_allclose(onnx_outputs(path, x.numpy()), ref, atol=1e-4, rtol=1e-4)
    assert model_ck["n_outputs"] == (8 + 3) * 2  # the electrodes and the fiducials, 2D
    with pytest.raises(ConfigError, match="predict.input: 'nowhere' is neither"):
        predict(compose(base + [f"predict.model={model_pt}", "predict.input=nowhere"]), progress=False)
    with pytest.raises(ArtifactError, match="missing.pt: not found"):
        predict(compose(base + [f"predict.model={tmp_path / 'missing.pt'}", f"predict.input={cap}"]), progress=False)
