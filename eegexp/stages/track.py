"""Track: every run of the study in MLflow, and its losses as TensorBoard event files, after the report.

``eegexp track`` (the ``track`` rule, one job once the report is written)
``mlflow ui --backend-store-uri sqlite:///results/tiny/tracking/mlflow.db``   then http://127.0.0.1:5000
``tensorboard --logdir results/tiny/tracking/tensorboard``

Each run of the grid becomes one MLflow run (named as the grid names it, tagged with the study and the
digest of what it logs): its training config as parameters, its per-epoch losses as metric histories,
Table 1's metrics, the fiducials' and each runtime's latency as metrics, and its metrics.json, history.csv
and train.json as files; the report (Table 1, the figures) is one more run. A run whose digest the store
holds already is not logged again, so rerunning the study duplicates nothing; one trained or evaluated
anew is logged beside the old. Logging from the study's files in one job keeps MLflow out of the
trainings: they import nothing more.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import time
from pathlib import Path

import hydra
import pandas as pd
import yaml
from omegaconf import DictConfig

from ..artifacts import tracking as art
from ..artifacts.layout import Layout, RunDir, TrackingDir, run_name
from ..artifacts.runs import read_history, read_metrics, read_summary
from ..core.errors import ArtifactError, ConfigError
from . import CONF_PATH, run_app, run_stage

log = logging.getLogger("eegexp.track")

PARAM_SECTIONS = ("seed", "model", "modality", "target", "train", "dataset")  # what makes a run of the grid
TAG = "eegexp"


# --- what a run is, from its files -------------------------------------------------------------------

def flatten(obj, prefix: str = "") -> dict[str, str]:
    """Nested config values as MLflow parameters: dotted keys, values as text."""
    if isinstance(obj, dict):
        out: dict[str, str] = {}
        for k, v in obj.items():
            out.update(flatten(v, f"{prefix}{k}."))
        return out
    return {prefix[:-1]: json.dumps(obj) if isinstance(obj, list) else str(obj)}


def training_config(run: RunDir, study: Path) -> dict:
    """The composed config the run was trained with (Hydra's record of the training job), the study's own
    folder written as ``<study>``."""
    found = sorted(run.path.glob(".hydra/train*/config.yaml"))
    if not found:
        raise ArtifactError(f"{run.path}/.hydra/: no config.yaml of its training (was it trained by eegexp train?)")
    text = found[0].read_text().replace(str(study.resolve()), "<study>").replace(str(study), "<study>")
    return yaml.safe_load(text)


def run_record(run: RunDir, study: Path) -> dict:
    """What one run logs: its parameters, per-epoch metrics, final metrics, files, and their digest."""
    cfg = training_config(run, study)
    params = flatten({k: cfg[k] for k in PARAM_SECTIONS if k in cfg})
    history = read_history(run.history)
    metrics, summary = read_metrics(run.metrics), read_summary(run.summary)
    final = {f"{ref}.{k}": metrics[ref][k] for ref in ("generated", "manual", "fiducials") if ref in metrics
             for k in ("mae", "rmae", "acc", "dist_mean", "dist_p95") if k in metrics[ref]}
    final.update({f"latency_ms.{r['runtime']}": r["latency_ms"] for r in metrics.get("runtimes", [])})
    final.update({k: summary[k] for k in ("best_val_loss", "best_epoch", "mean_predictor_val_loss") if k in summary})
    final["train_seconds"] = summary["seconds"]
    files = [run.metrics, run.history, run.summary]
    digest = hashlib.sha256(json.dumps(params, sort_keys=True).encode() + b"".join(p.read_bytes() for p in files))
    return {"params": params, "history": history, "final": final, "files": files, "digest": digest.hexdigest()[:16],
            "unit": metrics.get("unit", "")}


def report_record(L: Layout) -> dict:
    files = [L.report.file("table1.md"), L.report.file("table1.csv"), *sorted(L.report.figures_dir.glob("*.png"))]
    files = [p for p in files if p.exists()]
    if not files:
        raise ArtifactError(f"{L.report.path}: no Table 1 (run the report first)")
    return {"files": files, "digest": hashlib.sha256(b"".join(p.read_bytes() for p in files)).hexdigest()[:16]}


# --- MLflow ------------------------------------------------------------------------------------------

def mlflow_store(out: TrackingDir, uri: str | None, experiment: str):
    """The client and experiment id of the store (a local SQLite store under ``tracking/`` by default)."""
    from mlflow import MlflowClient

    local = uri is None
    if local:
        out.path.mkdir(parents=True, exist_ok=True)
        uri = f"sqlite:///{out.store.resolve()}"
    client = MlflowClient(tracking_uri=uri)
    exp = client.get_experiment_by_name(experiment)
    if exp is None:
        exp_id = client.create_experiment(experiment, artifact_location=out.artifacts.resolve().as_uri() if local else None)
    else:
        exp_id = exp.experiment_id
    return client, exp_id, uri


def logged_run(client, exp_id: str, name: str, digest: str) -> str | None:
    """The MLflow run of this study that holds ``name`` with this digest already, if any."""
    found = client.search_runs([exp_id], filter_string=f"tags.`{TAG}.run` = '{name}' and tags.`{TAG}.digest` = '{digest}'",
                               max_results=1)
    return found[0].info.run_id if found else None


def log_run(client, exp_id: str, name: str, rec: dict, study_tags: dict) -> str:
    from mlflow.entities import Metric, Param

    now = int(time.time() * 1000)
    run = client.create_run(exp_id, run_name=name, tags={**study_tags, f"{TAG}.run": name, f"{TAG}.digest": rec["digest"]})
    rid = run.info.run_id
    metrics = []
    for row in rec.get("history", pd.DataFrame()).to_dict("records"):
        step = int(row["epoch"])
        metrics += [Metric(k, float(v), now, step) for k, v in row.items()
                    if k not in ("epoch", "seconds") and isinstance(v, (int, float)) and math.isfinite(v)]
    metrics += [Metric(k, float(v), now, 0) for k, v in rec.get("final", {}).items()
                if isinstance(v, (int, float)) and math.isfinite(v)]
    params = [Param(k, v[:6000]) for k, v in rec.get("params", {}).items()]
    for i in range(0, len(params), 100):  # a batch takes at most 100 parameters and 1000 metrics
        client.log_batch(rid, params=params[i:i + 100])
    for i in range(0, len(metrics), 1000):
        client.log_batch(rid, metrics=metrics[i:i + 1000])
    for p in rec["files"]:
        client.log_artifact(rid, str(p))
    client.set_terminated(rid)
    return rid


# --- TensorBoard -------------------------------------------------------------------------------------

def write_events(folder: Path, rec: dict) -> bool:
    """The run's per-epoch losses as event files in ``folder`` (rewritten where its digest changed);
    whether it wrote them."""
    import shutil

    from tensorboard.summary import Writer

    mark = folder / "digest.txt"
    if mark.exists() and mark.read_text() == rec["digest"]:
        return False
    shutil.rmtree(folder, ignore_errors=True)
    w = Writer(str(folder))
    for row in rec["history"].to_dict("records"):
        for k, v in row.items():
            if k != "epoch" and isinstance(v, (int, float)) and math.isfinite(v):
                w.add_scalar(k, float(v), int(row["epoch"]))
    w.close()
    mark.write_text(rec["digest"])
    return True


# --- the stage ---------------------------------------------------------------------------------------

def track(cfg: DictConfig, progress: bool = True) -> Path:
    tc = cfg.tracking
    if not (tc.mlflow or tc.tensorboard):
        raise ConfigError("tracking: tracking.mlflow and tracking.tensorboard are both false: nothing to track")
    study = Path(cfg.paths.root)
    L, out = Layout(study), TrackingDir(cfg.out_dir)
    names = [run_name(a, m, t) for a in cfg.grid.archs for m in cfg.grid.modalities for t in cfg.grid.targets]
    names = [n for n in names if L.run(n).metrics.exists()]
    if not names:
        raise ArtifactError(f"{L.runs_dir}: no run of the grid has its metrics.json (run the evaluate stage)")
    records = {n: run_record(L.run(n), study) for n in names}
    experiment = str(tc.experiment or cfg.experiment_name)
    logged: dict[str, dict] = {}
    uri = None
    if tc.mlflow:
        client, exp_id, uri = mlflow_store(out, tc.uri, experiment)
        study_tags = {f"{TAG}.study": str(cfg.experiment_name), f"{TAG}.study_path": str(study.resolve())}
        for name, rec in {**records, "report": report_record(L)}.items():
            rid = logged_run(client, exp_id, name, rec["digest"])
            new = rid is None
            if new:
                rid = log_run(client, exp_id, name, rec, {**study_tags, f"{TAG}.kind": "report" if name == "report" else "run"})
            logged[name] = {"run_id": rid, "digest": rec["digest"], "new": new}
        log.info("MLflow: %d of %d runs logged anew into %s (experiment %s)", sum(r["new"] for r in logged.values()),
                 len(logged), uri, experiment)
    if tc.tensorboard:
        wrote = sum(write_events(out.tensorboard / n, rec) for n, rec in records.items())
        log.info("TensorBoard: %d of %d runs' event files written to %s", wrote, len(records), out.tensorboard)
    art.write_runs(out.runs, {"store": uri, "experiment": experiment, "runs": logged,
                              "tensorboard": str(out.tensorboard) if tc.tensorboard else None})
    print(f"eegexp track: {len(records)} runs of {experiment}"
          + (f" in MLflow ({uri}; mlflow ui --backend-store-uri {uri})" if uri else "")
          + (f", TensorBoard: tensorboard --logdir {out.tensorboard}" if tc.tensorboard else ""))
    return out.runs


@hydra.main(version_base="1.3", config_path=CONF_PATH, config_name="config")
def app(cfg: DictConfig) -> None:
    run_stage("track", track, cfg)


def main() -> None:
    run_app("track", app)


if __name__ == "__main__":
    main()
