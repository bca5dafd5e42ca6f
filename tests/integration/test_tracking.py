"""Experiment tracking: the shared study's runs read back from the MLflow store its ``track`` job wrote
(params, per-epoch metrics, Table 1's metrics, a file), its TensorBoard event files read back, and a second
logging that adds nothing."""

import json
import shutil

import pandas as pd
import pytest

from eegexp.artifacts.tracking import read_runs
from tests.helpers import STUDY_RUNS as GRID

# beside the e2e test, which deletes the shared study's report and reruns it (and so the track job): these
# read the study's tracking folder, so they run on that test's worker, never while it rebuilds
pytestmark = pytest.mark.xdist_group("checkout")


@pytest.fixture
def tracked(trained_study, tmp_path):
    """A copy of the trained study's tracking folder (the tests log into it again) and the study."""
    root, overrides = trained_study
    out = tmp_path / "tracking"
    shutil.copytree(root / "tracking", out)
    return root, overrides, out


def test_mlflow_holds_every_run_of_the_grid_with_its_config_losses_and_metrics(tracked, tmp_path):
    from mlflow import MlflowClient

    root, _, out = tracked
    rec = read_runs(out / "runs.json")
    assert len(rec["runs"]) == GRID + 1  # and the report
    client = MlflowClient(tracking_uri=f"sqlite:///{out / 'mlflow.db'}")
    exp = client.get_experiment_by_name(rec["experiment"])
    found = client.search_runs([exp.experiment_id])
    runs = {r.info.run_name: r for r in found}
    # one MLflow run per run of the grid, whether the track job ran once or again after a rebuilt report
    assert len(runs) == GRID + 1 and "report" in runs and len(found) <= GRID + 2, [r.info.run_name for r in found]
    assert {n: r.info.run_id for n, r in runs.items() if n != "report"} == \
        {n: r["run_id"] for n, r in rec["runs"].items() if n != "report"}
    run = runs["densenet121-rgbd-3d"]
    assert run.data.tags["eegexp.study"] == "tiny" and run.data.tags["eegexp.digest"] == rec["runs"]["densenet121-rgbd-3d"]["digest"]
    p = run.data.params
    assert p["model.name"] == "densenet121" and p["modality.name"] == "rgbd" and p["target.name"] == "3d"
    assert p["train.epochs"] == "2" and p["dataset.scale"] == "0.25"
    metrics = json.loads((root / "runs" / "densenet121-rgbd-3d" / "metrics.json").read_text())
    assert run.data.metrics["generated.mae"] == pytest.approx(metrics["generated"]["mae"])
    assert run.data.metrics["manual.mae"] == pytest.approx(metrics["manual"]["mae"])
    assert run.data.metrics["latency_ms.torch"] > 0
    history = pd.read_csv(root / "runs" / "densenet121-rgbd-3d" / "history.csv")
    logged = client.get_metric_history(run.info.run_id, "val_loss")
    assert [m.step for m in logged] == history["epoch"].tolist()
    assert [m.value for m in logged] == pytest.approx(history["val_loss"].tolist())
    assert {a.path for a in client.list_artifacts(run.info.run_id)} == {"metrics.json", "history.csv", "train.json"}
    got = client.download_artifacts(run.info.run_id, "metrics.json", str(tmp_path))
    assert json.loads(open(got).read()) == metrics
    assert "table1.md" in {a.path for a in client.list_artifacts(runs["report"].info.run_id)}


def test_tensorboard_event_files_hold_each_runs_losses(tracked):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    from tensorboard.util import tensor_util

    root, _, out = tracked
    ea = EventAccumulator(str(out / "tensorboard" / "seresnext50-d-2d"))
    ea.Reload()
    history = pd.read_csv(root / "runs" / "seresnext50-d-2d" / "history.csv")
    assert {"train_loss", "val_loss", "val_mae"} <= set(ea.Tags()["tensors"])
    vals = [(e.step, float(tensor_util.make_ndarray(e.tensor_proto))) for e in ea.Tensors("val_loss")]
    assert [s for s, _ in vals] == history["epoch"].tolist()
    assert [v for _, v in vals] == pytest.approx(history["val_loss"].tolist(), rel=1e-6)  # float32 in the events


def test_logging_the_study_again_adds_nothing(tracked):
    from mlflow import MlflowClient

    from eegexp.config.composition import compose
    from eegexp.stages.track import track

    root, overrides, out = tracked
    before = {f.name: f.stat().st_mtime_ns for f in (out / "tensorboard" / "densenet121-d-2d").iterdir()}
    track(compose([*overrides, f"out_dir={out}"]), progress=False)
    rec = read_runs(out / "runs.json")
    assert not any(r["new"] for r in rec["runs"].values())
    client = MlflowClient(tracking_uri=f"sqlite:///{out / 'mlflow.db'}")
    exp = client.get_experiment_by_name(rec["experiment"])
    assert len(client.search_runs([exp.experiment_id])) == GRID + 1
    assert {f.name: f.stat().st_mtime_ns for f in (out / "tensorboard" / "densenet121-d-2d").iterdir()} == before
