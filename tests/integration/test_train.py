"""The dataset and train stages: arrays, history, resume after kill, the Hydra sweep."""

import json
import signal
import subprocess
import sys
import time

import numpy as np
import pandas as pd
import pytest
import torch

from eegexp.artifacts.dataset import read_dataset as load_dataset
from eegexp.artifacts.runs import RESUMABLE
from eegexp.learn.data import from_crop
from tests.helpers import ROOT, start_prefork_server, train_cfg, wait_for_line


def test_dataset_arrays_and_targets(study):
    r, _ = study
    ds = load_dataset(r / "dataset" / "train")
    meta = ds["meta"]
    F = len(meta["frames"])
    h, w = meta["input_size"]
    assert ds["rgb"].shape == (F, h, w, 3) and ds["depth"].shape == (F, h, w)
    assert isinstance(ds["rgb"], np.memmap)
    assert ds["targets_2d"].shape == (F, 8 + 3, 2) and ds["targets_3d"].shape == (F, 8 + 3, 3)  # and the fiducials
    # a target moved back out of the crop lands on the label it came from
    lab = pd.read_parquet(r / "labels" / "train.parquet")
    b = meta["crop_box"]
    box = (b["u0"], b["v0"], b["width"], b["height"])
    f0 = meta["frames"][3]
    want = lab[lab.frame == f0].set_index("electrode").loc[meta["electrodes"], ["u", "v"]].to_numpy()
    np.testing.assert_allclose(from_crop(ds["targets_2d"][3], box), want)
    # the test session shares the training crop
    assert load_dataset(r / "dataset" / "test")["meta"]["crop_box"] == b


def test_training_writes_history_and_a_weights_only_model(study, tmp_path):
    from eegexp.stages.train import train

    r, base = study
    out = tmp_path / "run"
    with pytest.warns(UserWarning, match="random weights"):
        summary = train(train_cfg(r, base, out, "train.epochs=2"), progress=False)
    hist = pd.read_csv(out / "history.csv")
    assert list(hist.columns) == ["epoch", "lr", "train_loss", "val_loss", "val_mae", "seconds"]
    assert hist["epoch"].tolist() == [1, 2] and np.isfinite(hist["val_loss"]).all()
    assert hist["lr"].iloc[1] == pytest.approx(hist["lr"].iloc[0] * 0.5)  # tiny: halved every epoch
    ck = torch.load(out / "model.pt", weights_only=True)
    assert ck["modality"] == "rgbd" and ck["target"] == "2d" and len(ck["norm"]["input_mean"]) == 4
    assert summary["best_epoch"] in (1, 2) and summary["mean_predictor_val_loss"] > 0
    # one copy of the best weights on disk (model.pt is best.pt's hard link), and the finished run's
    # checkpoint holds neither weights nor optimizer state: nothing resumes from it
    assert (out / "model.pt").stat().st_ino == (out / "best.pt").stat().st_ino
    last = torch.load(out / "last.pt", weights_only=True)
    assert last["finished"] and last["epoch"] == 2 and not set(RESUMABLE) & last.keys()
    assert (out / "last.pt").stat().st_size < 100_000 < (out / "best.pt").stat().st_size
    # a rerun (Snakemake deletes model.pt, a declared output) restores it from best.pt, training nothing
    (out / "model.pt").unlink()
    with pytest.warns(UserWarning, match="random weights"):
        again = train(train_cfg(r, base, out, "train.epochs=2"), progress=False)
    assert again["best_epoch"] == summary["best_epoch"] and again["seconds"] == summary["seconds"]
    assert (out / "model.pt").read_bytes() == (out / "best.pt").read_bytes()


def test_bf16_training_learns_as_fp32_does(study, tmp_path):
    """train.precision=bf16 (autocast; on this CPU with its bf16 units): the same run in fp32 and
    bf16 from the same seed, on the same frames, fits them alike. Learning here is fitting the
    training frames: their loss falls to a fraction of its start in both, and the two curves stay
    close (bf16 keeps 8 bits of mantissa; the loss is computed in fp32)."""
    import warnings

    from eegexp.learn.models import cpu_has_bf16
    from eegexp.stages.train import train

    r, base = study
    runs = {}
    for p in ("fp32", "bf16"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # random weights
            s = train(train_cfg(r, base, tmp_path / p, f"train.precision={p}", "train.epochs=3", "train.lr=1e-3", "modality=d",
                                "train.lr_step_epochs=100", "train.val_fraction=0.1"), progress=False)
        runs[p] = pd.read_csv(tmp_path / p / "history.csv")["train_loss"].to_numpy()
        assert s["precision"] == p
    for p, loss in runs.items():
        assert loss[-2:].mean() < 0.5 * loss[0], (p, loss)
    ratio = runs["bf16"][-2:].mean() / runs["fp32"][-2:].mean()
    assert 0.5 < ratio < 2.0, (runs, ratio)
    if cpu_has_bf16():  # auto picks bf16 on a CPU with bf16 units, fp32 elsewhere
        assert json.loads((tmp_path / "bf16" / "train.json").read_text())["precision"] == "bf16"
    from eegexp.learn.models import resolve_precision

    assert resolve_precision("auto", torch.device("cpu")) == (torch.bfloat16 if cpu_has_bf16() else None)
    assert resolve_precision("fp32", torch.device("cpu")) is None


def test_nan_loss_stops_with_a_clear_error(study, tmp_path):
    from eegexp.learn.loop import TrainingError
    from eegexp.stages.train import train

    r, base = study
    with pytest.raises(TrainingError, match=r"nan: epoch 1 step \d+: the loss is (nan|inf)"):
        train(train_cfg(r, base, tmp_path / "nan", "train.lr=1e30", "train.epochs=2"), progress=False)


def test_killed_training_resumes_where_it_stopped(study, tmp_path, env):
    r, base = study
    out = tmp_path / "resume"
    args = [sys.executable, "-m", "eegexp", "train", *base, "model=densenet121", "modality=d", "target=3d",
            f"out_dir={out}", f"train.dataset_dir={r / 'dataset' / 'train'}", "train.epochs=3"]
    # the uninterrupted run at the end is forked from a prefork server (eegexp/prefork.py), which
    # imports the train stage meanwhile: it has to be what a process of its own computes
    sock, server_log = tmp_path / "prefork.socket", tmp_path / "prefork.log"
    server = start_prefork_server(sock, server_log, env, "--preload", "eegexp.stages.train")
    proc = subprocess.Popen(args, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    hist = out / "history.csv"
    deadline = time.time() + 300
    while time.time() < deadline and proc.poll() is None:
        if hist.exists() and len(pd.read_csv(hist)) >= 1:
            break
        time.sleep(0.1)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done = torch.load(out / "last.pt", weights_only=True)["epoch"]
    before = pd.read_csv(hist)
    assert 1 <= done < 3, "the run was not interrupted mid-way"
    r2 = subprocess.run(args, cwd=ROOT, env=env, capture_output=True, text=True)
    assert r2.returncode == 0, r2.stderr[-2000:]
    assert f"after epoch {done}" in r2.stderr
    h = pd.read_csv(hist)
    assert h["epoch"].tolist() == [1, 2, 3]
    # the epochs before the kill are kept as they were, not re-run
    pd.testing.assert_frame_equal(h.iloc[: len(before)], before)
    assert json.loads((out / "train.json").read_text())["epochs"] == 3
    # and the resumed run is the uninterrupted one: same seed, same CPU threads, the optimizer, the
    # schedule and both random generators restored from last.pt. Its losses are the same to the last bit,
    # and so are the best weights (the last epoch's where it is the best)
    whole = tmp_path / "whole"
    wait_for_line(server_log, "serving at", server)
    forked = [sys.executable, "-m", "eegexp.prefork", *(f"out_dir={whole}" if a == f"out_dir={out}" else a for a in args[3:])]
    r3 = subprocess.run(forked, cwd=ROOT, env={**env, "EEGEXP_PREFORK": str(sock)}, capture_output=True, text=True)
    server.terminate()
    server.wait(timeout=60)
    assert r3.returncode == 0, r3.stderr[-2000:]
    assert "job " in server_log.read_text() and "exit 0" in server_log.read_text(), server_log.read_text()
    pd.testing.assert_frame_equal(h.drop(columns=["seconds"]), pd.read_csv(whole / "history.csv").drop(columns=["seconds"]),
                                  check_exact=True)
    a, b = (torch.load(d / "best.pt", weights_only=True) for d in (out, whole))
    assert a["epoch"] == b["epoch"] and a["state_dict"].keys() == b["state_dict"].keys()
    diff = {k: (v.double() - b["state_dict"][k].double()).abs().max().item()
            for k, v in a["state_dict"].items() if v.is_floating_point()}
    assert max(diff.values()) == 0.0, sorted(diff.items(), key=lambda kv: -kv[1])[:5]


def test_hydra_sweep_writes_the_run_layout(study, env):
    r, base = study
    args = [sys.executable, "-m", "eegexp", "train", "-m", *base, "experiment_name=sweep", "model=densenet121",
            "modality=rgb,d", "target=2d", f"train.dataset_dir={r / 'dataset' / 'train'}", "train.epochs=1"]
    res = subprocess.run(args, cwd=ROOT, env=env, capture_output=True, text=True)
    assert res.returncode == 0, res.stderr[-2000:]
    from eegexp.artifacts.runs import read_history, read_model

    for run, modality, chans in (("densenet121-rgb-2d", "rgb", 3), ("densenet121-d-2d", "d", 1)):
        runs = r.parent / "sweep" / "runs"  # experiment_name=sweep: beside the study, not in its runs/
        m = read_model(runs / run / "model.pt")  # the run of each sweep job, in its own folder
        assert (m["arch"], m["modality"], m["target"], m["in_chans"], m["epoch"]) == ("densenet121", modality, "2d", chans, 1)
        assert m["n_outputs"] == 2 * len(m["electrodes"]) and m["config"]["modality"]["name"] == modality
        assert read_history(runs / run / "history.csv")["epoch"].tolist() == [1]


def test_optuna_sweep_searches_the_training_settings_in_folders_of_its_own(study, env):
    """``hydra/sweeper=eegexp_optuna``: three trials of one run, each trained in its own folder of the sweep
    with the settings Optuna sampled; the best value Optuna reports is the lowest validation loss of the
    trials, its parameters that trial's, and the grid's run folder is left alone."""
    import yaml

    from eegexp.artifacts.runs import read_model

    r, base = study
    args = [sys.executable, "-m", "eegexp", "train", "-m", *base, "experiment_name=optuna", "model=densenet121",
            "modality=d", "target=2d", f"train.dataset_dir={r / 'dataset' / 'train'}", "train.epochs=1",
            "hydra/sweeper=eegexp_optuna", "hydra.sweeper.n_trials=3"]
    res = subprocess.run(args, cwd=ROOT, env=env, capture_output=True, text=True)
    assert res.returncode == 0, res.stderr[-3000:]
    sweep = r.parent / "optuna" / "multirun" / "train"
    trials = {}
    for k in range(3):
        run = sweep / str(k) / "densenet121-d-2d"
        summary = json.loads((run / "train.json").read_text())
        cfg = read_model(run / "model.pt")["config"]["train"]
        trials[k] = (summary["best_val_loss"], {"train.lr": cfg["lr"], "train.batch_size": cfg["batch_size"],
                                                "train.lr_gamma": cfg["lr_gamma"]})
    assert len({json.dumps(p, sort_keys=True) for _, p in trials.values()}) == 3  # three settings tried
    best = yaml.safe_load((sweep / "optimization_results.yaml").read_text())
    loss, params = min(trials.values(), key=lambda t: t[0])
    assert best["best_value"] == pytest.approx(loss, rel=1e-12) and best["best_params"] == pytest.approx(params)
    assert not (r.parent / "optuna" / "runs").exists()  # no trial wrote the grid's run folder
