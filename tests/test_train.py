"""Dataset crops and targets, model shapes for every modality and target, training, resume
after a kill, and the Hydra sweep's layout."""

import json
import signal
import subprocess
import sys
import time

import numpy as np
import pandas as pd
import pytest
import torch

from eegexp.dataset import crop_box, from_crop, load_dataset, to_crop
from eegexp.train import CHANNELS, make_inputs, make_model

from .conftest import ROOT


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
    from omegaconf import OmegaConf

    dims = 2 if target == "2d" else 3
    model = make_model(OmegaConf.create({"name": name, "pretrained_file": None}), CHANNELS[modality], 8 * dims)
    assert any("random weights" in str(w.message) for w in recwarn)
    rgb = np.random.default_rng(0).integers(0, 255, (2, 64, 72, 3), dtype=np.uint8)
    depth = np.full((2, 64, 72), 900, np.uint16)
    depth[:, :5] = 0
    x = make_inputs(rgb if modality != "d" else None, depth if modality != "rgb" else None, modality,
                    [0.5] * CHANNELS[modality], [0.2] * CHANNELS[modality], torch.device("cpu"))
    assert x.shape == (2, CHANNELS[modality], 64, 72)
    if modality != "rgb":
        assert torch.all(x[:, -1, :5] == 0)  # missing depth: the normalized mean
    model.eval()
    with torch.no_grad():
        assert model(x).shape == (2, 8 * dims)


def test_local_imagenet_weights_load_and_adapt_the_first_conv(tmp_path):
    import timm
    from omegaconf import OmegaConf

    ref = timm.create_model("densenet121", pretrained=False)
    torch.save(ref.state_dict(), tmp_path / "densenet121.pth")
    cfg = OmegaConf.create({"name": "densenet121", "pretrained_file": None})
    m = make_model(cfg, 4, 24, weights_dir=str(tmp_path))
    assert m.features.conv0.weight.shape[1] == 4
    w = ref.features.denseblock1.denselayer1.conv1.weight
    assert torch.equal(m.features.denseblock1.denselayer1.conv1.weight, w)


def test_missing_weights_file_warns_and_a_wrong_model_name_fails(tmp_path):
    from omegaconf import OmegaConf

    from eegexp.errors import ConfigError

    with pytest.warns(UserWarning, match="does not exist"):
        make_model(OmegaConf.create({"name": "densenet121", "pretrained_file": str(tmp_path / "no.pth")}), 4, 24)
    with pytest.raises(ConfigError, match="model.name"):
        make_model(OmegaConf.create({"name": "no_such_net_42", "pretrained_file": None}), 3, 16)


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    """A small simulated study up to the datasets (train 12 frames, test 4)."""
    from eegexp.annotate import annotate
    from eegexp.calibrate import calibrate
    from eegexp.capture import capture
    from eegexp.config import compose
    from eegexp.dataset import dataset
    from eegexp.labels import labels

    root = tmp_path_factory.mktemp("trainstudy")
    base = [f"paths.results={root}", "capture.sessions.train.n_frames=12", "capture.sessions.test.n_frames=4",
            "dataset.scale=0.25"]
    r = root / "tiny"
    for s in ("calib", "train", "test"):
        capture(compose(base + [f"session={s}", f"out_dir={r / 'capture' / s}"]), progress=False)
    calibrate(compose(base + [f"out_dir={r / 'calibration'}"]), progress=False)
    annotate(compose(base + [f"out_dir={r / 'annotations'}"]), progress=False)
    for s in ("train", "test"):
        labels(compose(base + [f"session={s}", f"out_dir={r / 'labels'}"]), progress=False)
        dataset(compose(base + [f"session={s}", f"out_dir={r / 'dataset' / s}"]), progress=False)
    return r, base


def test_dataset_arrays_and_targets(study):
    r, _ = study
    ds = load_dataset(r / "dataset" / "train")
    meta = ds["meta"]
    F = len(meta["frames"])
    h, w = meta["input_size"]
    assert ds["rgb"].shape == (F, h, w, 3) and ds["depth"].shape == (F, h, w)
    assert isinstance(ds["rgb"], np.memmap)
    assert ds["targets_2d"].shape == (F, 8, 2) and ds["targets_3d"].shape == (F, 8, 3)
    # a target moved back out of the crop lands on the label it came from
    lab = pd.read_parquet(r / "labels" / "train.parquet")
    b = meta["crop_box"]
    box = (b["u0"], b["v0"], b["width"], b["height"])
    f0 = meta["frames"][3]
    want = lab[lab.frame == f0].set_index("electrode").loc[meta["electrodes"], ["u", "v"]].to_numpy()
    np.testing.assert_allclose(from_crop(ds["targets_2d"][3], box), want)
    # the test session shares the training crop
    assert load_dataset(r / "dataset" / "test")["meta"]["crop_box"] == b


def _train_cfg(r, base, out, *extra):
    from eegexp.config import compose

    return compose(base + ["model=densenet121", "modality=rgbd", "target=2d", f"out_dir={out}",
                           f"train.dataset_dir={r / 'dataset' / 'train'}", *extra])


def test_training_writes_history_and_a_weights_only_model(study, tmp_path):
    from eegexp.train import train

    r, base = study
    out = tmp_path / "run"
    with pytest.warns(UserWarning, match="random weights"):
        summary = train(_train_cfg(r, base, out, "train.epochs=2"), progress=False)
    hist = pd.read_csv(out / "history.csv")
    assert list(hist.columns) == ["epoch", "lr", "train_loss", "val_loss", "val_mae", "seconds"]
    assert hist["epoch"].tolist() == [1, 2] and np.isfinite(hist["val_loss"]).all()
    assert hist["lr"].iloc[1] == pytest.approx(hist["lr"].iloc[0] * 0.5)  # tiny: halved every epoch
    ck = torch.load(out / "model.pt", weights_only=True)
    assert ck["modality"] == "rgbd" and ck["target"] == "2d" and len(ck["norm"]["input_mean"]) == 4
    assert summary["best_epoch"] in (1, 2) and summary["mean_predictor_val_loss"] > 0


def test_nan_loss_stops_with_a_clear_error(study, tmp_path):
    from eegexp.train import TrainingError, train

    r, base = study
    with pytest.raises(TrainingError, match=r"nan: epoch 1 step \d+: the loss is (nan|inf)"):
        train(_train_cfg(r, base, tmp_path / "nan", "train.lr=1e30", "train.epochs=2"), progress=False)


def test_killed_training_resumes_where_it_stopped(study, tmp_path, env):
    r, base = study
    out = tmp_path / "resume"
    args = [sys.executable, "-m", "eegexp.train", *base, "model=densenet121", "modality=d", "target=3d",
            f"out_dir={out}", f"train.dataset_dir={r / 'dataset' / 'train'}", "train.epochs=6"]
    proc = subprocess.Popen(args, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    hist = out / "history.csv"
    deadline = time.time() + 300
    while time.time() < deadline and proc.poll() is None:
        if hist.exists() and len(pd.read_csv(hist)) >= 2:
            break
        time.sleep(0.1)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done = torch.load(out / "last.pt", weights_only=True)["epoch"]
    before = pd.read_csv(hist)
    assert 2 <= done < 6, "the run was not interrupted mid-way"
    r2 = subprocess.run(args, cwd=ROOT, env=env, capture_output=True, text=True)
    assert r2.returncode == 0, r2.stderr[-2000:]
    assert f"after epoch {done}" in r2.stderr
    h = pd.read_csv(hist)
    assert h["epoch"].tolist() == [1, 2, 3, 4, 5, 6]
    # the epochs before the kill are kept as they were, not re-run
    pd.testing.assert_frame_equal(h.iloc[: len(before)], before)
    assert json.loads((out / "train.json").read_text())["epochs"] == 6


def test_hydra_sweep_writes_the_run_layout(study, env):
    r, base = study
    args = [sys.executable, "-m", "eegexp.train", "-m", *base, "model=densenet121", "modality=rgb,d",
            "target=2d", f"train.dataset_dir={r / 'dataset' / 'train'}", "train.epochs=1"]
    res = subprocess.run(args, cwd=ROOT, env=env, capture_output=True, text=True)
    assert res.returncode == 0, res.stderr[-2000:]
    for run in ("densenet121-rgb-2d", "densenet121-d-2d"):
        assert (r / "runs" / run / "model.pt").exists() and (r / "runs" / run / "history.csv").exists()


def test_predict_on_new_frames_matches_evaluate_and_onnx(study, tmp_path):
    """``eegexp predict`` preprocesses a frame exactly as the dataset did: on the test session its
    positions equal the evaluate stage's; a PNG input gives the same; ONNX Runtime agrees."""
    from eegexp.camera import RGBDCamera
    from eegexp.config import compose
    from eegexp.errors import ArtifactError, ConfigError
    from eegexp.evaluate import evaluate
    from eegexp.predict import export_onnx, onnx_outputs, predict
    from eegexp.train import make_inputs, train

    r, base = study
    cap = r / "capture" / "test"
    for target in ("3d", "2d"):
        run = tmp_path / f"run{target}"
        with pytest.warns(UserWarning, match="random weights"):
            train(_train_cfg(r, base, run, "train.epochs=1", f"target={target}"), progress=False)
        evaluate(compose(base + ["modality=rgbd", f"target={target}", f"out_dir={run}",
                                 f"evaluate.dataset_dir={r / 'dataset' / 'test'}",
                                 f"evaluate.manual={tmp_path / 'none.csv'}", "evaluate.latency_runs=1"]), progress=False)
        ev = pd.read_parquet(run / "predictions.parquet")
        out = predict(compose(base + [f"predict.model={run / 'model.pt'}", f"predict.input={cap}",
                                      f"predict.out={tmp_path / target / 'p.csv'}"]), progress=False)
        got = pd.read_csv(out).merge(ev, on=["frame", "electrode"], suffixes=("", "_ev"))
        assert len(got) == 4 * 8
        cols = ["x", "y", "z"] if target == "3d" else ["u", "v"]
        for c in cols:
            np.testing.assert_allclose(got[c], got[f"{c}_ev"], atol=1e-3)
        cam = RGBDCamera.load(cap / "camera.json").depth
        if target == "3d":  # the pixel of a 3D prediction is its projection
            np.testing.assert_allclose(got[["u", "v"]], cam.project(got[["x", "y", "z"]].to_numpy()), atol=1e-6)
        else:  # the 3D point of a 2D prediction lies on the pixel's ray
            ok = got["z"].notna()
            assert ok.mean() > 0.5
            np.testing.assert_allclose(cam.project(got.loc[ok, ["x", "y", "z"]].to_numpy()),
                                       got.loc[ok, ["u", "v"]].to_numpy(), atol=1e-3)
    # a single color PNG (its depth PNG and ../camera.json found beside it) gives the same numbers
    one = predict(compose(base + [f"predict.model={run / 'model.pt'}", f"predict.input={cap / 'frames' / '000002_color.png'}",
                                  f"predict.out={tmp_path / 'one.csv'}"]), progress=False)
    a = pd.read_csv(one)
    b = pd.read_csv(tmp_path / "2d" / "p.csv")
    pd.testing.assert_frame_equal(a, b[b.frame == 2].reset_index(drop=True))
    # frames from a camera (here the replay device, which plays the test session back) give the same too
    cam = predict(compose(base + ["rig=replay", f"replay_dir={r / 'capture'}", "session=test", "predict.input=camera",
                                  "predict.n_frames=2", f"predict.model={run / 'model.pt'}",
                                  f"predict.out={tmp_path / 'cam.csv'}"]), progress=False)
    pd.testing.assert_frame_equal(pd.read_csv(cam), b[b.frame < 2].reset_index(drop=True))
    # ONNX: the exported network gives PyTorch's outputs
    model_ck = torch.load(run / "model.pt", weights_only=True)
    from eegexp.evaluate import load_model

    model, ck = load_model(run / "model.pt", torch.device("cpu"))
    ds = load_dataset(r / "dataset" / "test")
    x = make_inputs(np.asarray(ds["rgb"]), np.asarray(ds["depth"]), "rgbd", ck["norm"]["input_mean"],
                    ck["norm"]["input_std"], torch.device("cpu"))
    path = export_onnx(model, x[:1], tmp_path / "m.onnx")
    with torch.no_grad():
        ref = model(x).numpy()
    np.testing.assert_allclose(onnx_outputs(path, x.numpy()), ref, atol=1e-4, rtol=1e-4)
    assert model_ck["n_outputs"] == 16
    with pytest.raises(ConfigError, match="predict.input: 'nowhere' is neither"):
        predict(compose(base + [f"predict.model={run / 'model.pt'}", "predict.input=nowhere"]), progress=False)
    with pytest.raises(ArtifactError, match="missing.pt: not found"):
        predict(compose(base + [f"predict.model={tmp_path / 'missing.pt'}", f"predict.input={cap}"]), progress=False)
