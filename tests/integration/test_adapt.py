"""The adapt stage on the shared study: a trained run fine-tuned on k manually labelled frames, written as a
run like any other; bad input is one line and nothing written."""

import json
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
import torch

from eegexp.artifacts.runs import read_model
from eegexp.config.composition import compose
from eegexp.core.errors import ArtifactError, ConfigError
from eegexp.learn.adapt import draw_frames
from eegexp.stages.adapt import adapt
from eegexp.stages.evaluate import evaluate
from tests.helpers import ROOT

RUN = ["model=densenet121", "modality=rgbd", "target=3d"]


def adapt_cfg(study, out, *extra):
    root, base = study
    return compose([*base, *RUN, "session=test", f"out_dir={out}", "adapt.method.epochs=2", "adapt.method.k=3",
                    *extra])


def test_adapt_trains_on_exactly_its_k_frames_and_writes_a_run_evaluate_takes(trained_study, tmp_path):
    root, base = trained_study
    out = tmp_path / "adapted-k3"
    summary = adapt(adapt_cfg(trained_study, out, "adapt.method.freeze=bn"), progress=False)
    manual = pd.read_csv(root / "annotations" / "manual.csv")
    drawn = draw_frames(manual["frame"].unique(), 3, 0, "k")
    files = json.loads((out / "train.json").read_text())
    assert files == json.loads(json.dumps(summary))
    assert sorted(files["frames_trained"] + files["frames_validated"]) == drawn.tolist()
    assert len(files["frames_validated"]) == 1 and files["train_frames"] == 2
    assert files["adapt"] == {"source": str(root / "runs" / "densenet121-rgbd-3d" / "model.pt"), "session": "test",
                              "mode": "adapted", "k": 3, "freeze": "bn", "labels": "manual",
                              "labels_file": str(root / "annotations" / "manual.csv")}
    src, ck = read_model(root / "runs" / "densenet121-rgbd-3d" / "model.pt"), read_model(out / "model.pt")
    # the source's window, input size and standardization: its outputs mean what the source's meant
    for k in ("crop_box", "input_size", "norm", "electrodes", "depth_camera"):
        assert ck[k] == src[k], k
    # freeze=bn: the batch-norm layers keep the source's statistics and weights; the convolutions learn
    sd, s0 = ck["state_dict"], src["state_dict"]
    bn = [k for k in sd if k.endswith("running_mean")]
    assert bn and all(torch.equal(sd[k], s0[k]) for k in bn)
    assert all(torch.equal(sd[k.replace("running_mean", "weight")], s0[k.replace("running_mean", "weight")]) for k in bn)
    assert any(not torch.equal(sd[k], s0[k]) for k in sd if "conv" in k)
    # a run like any other: evaluate takes its folder
    res = evaluate(compose([*base, *RUN, f"out_dir={out}", f"evaluate.dataset_dir={root / 'dataset' / 'test'}",
                            f"evaluate.manual={root / 'annotations' / 'manual.csv'}",
                            f"evaluate.calibration_dataset_dir={root / 'dataset' / 'train'}"]), progress=False)
    assert np.isfinite(res["generated"]["mae"]) and (out / "metrics.json").exists()


def test_scratch_and_reference_are_new_networks_on_the_same_window(trained_study, tmp_path):
    root, _ = trained_study
    src = read_model(root / "runs" / "densenet121-rgbd-3d" / "model.pt")
    out = tmp_path / "reference-kall"
    summary = adapt(adapt_cfg(trained_study, out, "adapt.method.mode=reference", "adapt.method.k=null"), progress=False)
    labelled = pd.read_parquet(root / "labels" / "test.parquet")["frame"].nunique()
    assert summary["train_frames"] + summary["val_frames"] == labelled and summary["adapt"]["labels"] == "generated"
    ck = read_model(out / "model.pt")
    assert ck["crop_box"] == src["crop_box"] and ck["norm"] != src["norm"]  # its own standardization
    assert not torch.equal(ck["state_dict"]["classifier.weight"], src["state_dict"]["classifier.weight"])


@pytest.mark.parametrize("case", ["k", "cap", "modality"])
def test_bad_input_is_one_line_and_writes_nothing(trained_study, tmp_path, case):
    root, _ = trained_study
    out = tmp_path / "out"
    if case == "k":
        cfg, err, match = adapt_cfg(trained_study, out, "adapt.method.k=6"), ConfigError, \
            r"adapt.method.k: 6 frames asked for, but 5 labelled frames are there"
    elif case == "cap":
        manual = pd.read_csv(root / "annotations" / "manual.csv")
        manual.loc[manual.index[:1], "electrode"] = "Oz9"
        manual.to_csv(tmp_path / "manual.csv", index=False)
        cfg, err, match = adapt_cfg(trained_study, out, f"adapt.manual={tmp_path / 'manual.csv'}"), ArtifactError, \
            r"labels electrodes \['Oz9'\] the source network .* does not know: the labels of another cap"
    else:
        cfg, err, match = adapt_cfg(trained_study, out, "modality=rgb", "adapt.source="
                                    f"{root / 'runs' / 'densenet121-rgbd-3d' / 'model.pt'}"), ConfigError, \
            r"adapt.source: .* is a densenet121-rgbd-3d run, not densenet121-rgb-3d \(modality rgbd\)"
    with pytest.raises(err, match=match):
        adapt(cfg, progress=False)
    assert not out.exists()


def test_the_command_line_says_a_bad_k_in_one_line(trained_study, tmp_path):
    root, base = trained_study
    r = subprocess.run([sys.executable, "-m", "eegexp", "adapt", *base, *RUN, "session=test", "adapt.method.k=99",
                        f"out_dir={tmp_path / 'out'}"], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 1 and r.stderr.strip().splitlines() == [
        "eegexp adapt: error: adapt.method.k: 99 frames asked for, but 5 labelled frames are there"], r.stderr
    assert not [p.name for p in (tmp_path / "out").glob("*") if p.name != ".hydra"]  # Hydra's record of the config only
