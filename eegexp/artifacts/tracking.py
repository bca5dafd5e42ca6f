"""Experiment tracking (``tracking/``): every run of the study logged to MLflow (its config values, per-epoch
losses, Table 1's metrics, latency, its files) and its losses as TensorBoard event files; ``runs.json``
says which MLflow run holds which run of the grid, so that logging the same run again adds nothing."""

from __future__ import annotations

from pathlib import Path

from ..core.io import read_json, write_json
from .spec import FileSpec, Key

RUNS = FileSpec(
    "tracking/runs.json",
    "Where the study's runs are tracked: the MLflow store and experiment, and per run of the grid (and the "
    "study's report) the MLflow run that holds it. Open the store with `mlflow ui --backend-store-uri "
    "sqlite:///results/E/tracking/mlflow.db`; the event files with `tensorboard --logdir results/E/tracking/tensorboard`.",
    keys=(
        Key("store", "str | null", "the MLflow tracking URI (tracking.uri; default: sqlite:///results/E/tracking/mlflow.db; "
            "null: tracking.mlflow false)"),
        Key("experiment", "str", "the MLflow experiment (tracking.experiment; default: the study's experiment_name)"),
        Key("runs", "object", "run name -> {run_id, digest, new}: the MLflow run, the digest of what it logged "
            "(the run's training config, history and metrics), and whether this job logged it (false: the store "
            "held it already)"),
        Key("tensorboard", "str | null", "the folder of the TensorBoard event files (null: tracking.tensorboard false)"),
    ),
    writer="track",
    notes=("The store (`mlflow.db`, its artifacts under `artifacts/`) and `tensorboard/` are kept across reruns: "
           "a run whose digest is in the store already is not logged again; one whose training or evaluation "
           "changed is logged as a new MLflow run beside the old.",),
)

SPECS = (RUNS,)


def write_runs(path: str | Path, record: dict) -> Path:
    RUNS.require_keys(record, path, "the tracking record")
    return write_json(path, record)


def read_runs(path: str | Path) -> dict:
    rec = read_json(path)
    RUNS.require_keys(rec, path, "the tracking record")
    return rec
