"""The tiny experiment through snakemake itself, plus the workflow's dry run and lint."""

import json
import re
import shutil
import subprocess
import sys

import pandas as pd
import pytest

from ..conftest import ROOT

SNAKEMAKE = [sys.executable, "-m", "snakemake"]


def run(args, **kw):
    return subprocess.run([*SNAKEMAKE, *args], cwd=ROOT, capture_output=True, text=True, **kw)


def test_dry_run_prints_the_dag(tmp_path):
    r = run(["-n", "--config", f"paths={{results: {tmp_path}}}"])
    assert r.returncode == 0, r.stderr
    assert "capture" in r.stdout and "calibrate" in r.stdout and "total" in r.stdout


def test_dry_run_plans_the_paper_experiment(tmp_path):
    r = run(["-n", "--config", "experiment=paper", f"paths={{results: {tmp_path}}}"])
    assert r.returncode == 0, r.stderr
    assert f"{tmp_path}/paper/capture/train/frames.csv" in r.stdout


def test_lint_is_clean():
    r = run(["--lint"])
    assert r.returncode == 0, r.stdout + r.stderr


def test_bad_override_fails_before_any_job(tmp_path):
    r = run(["-n", "--config", "capture={sessions: {test: {n_frames: -1}}}", f"paths={{results: {tmp_path}}}"])
    assert r.returncode != 0
    assert "capture.sessions.test.n_frames: -1 must be >= 1" in r.stdout + r.stderr


@pytest.mark.e2e
def test_tiny_experiment_runs_through_snakemake(tmp_path):
    r = run(["--cores", "2", "--config", f"paths={{results: {tmp_path}}}"])
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    root = tmp_path / "tiny"
    for session, n in (("calib", 14), ("train", 24), ("test", 8)):
        frames = pd.read_csv(root / "capture" / session / "frames.csv")
        assert len(frames) == n
        assert (root / "capture" / session / "frames" / f"{n - 1:06d}_depth.png").exists()
        bench = pd.read_csv(root / "benchmarks" / f"capture.{session}.tsv", sep="\t")
        assert bench["s"].iloc[0] > 0
        assert (root / "logs" / f"capture.{session}.log").exists()
    handeye = root / "calibration" / "handeye.json"
    assert handeye.exists()
    rep = pd.read_csv(root / "calibration" / "report.csv")
    assert set(rep["method"]) == {"qr24", "qr24_refine", "shah", "li"}
    assert (root / "benchmarks" / "calibrate.tsv").exists()
    for session, n in (("train", 24), ("test", 8)):
        assert pd.read_parquet(root / "labels" / f"{session}.parquet")["frame"].nunique() == n
    q = pd.read_csv(root / "labels" / "quality.csv")
    assert set(q["reference"]) >= {"manual", "truth"}
    runs = sorted(p.name for p in (root / "runs").iterdir() if (p / "model.pt").exists())
    assert len(runs) == 12 and "seresnext50-rgbd-3d" in runs
    hist = pd.read_csv(root / "runs" / "densenet121-rgb-2d" / "history.csv")
    assert len(hist) == 2 and hist["val_loss"].notna().all()
    metrics = json.loads((root / "runs" / "seresnext50-d-3d" / "metrics.json").read_text())
    assert metrics["generated"]["mae"] > 0 and metrics["manual"]["mae"] > 0 and metrics["latency_ms"]["cpu"] > 0
    md = (root / "report" / "table1.md").read_text()
    assert len([ln for ln in md.splitlines() if ln.startswith("| ")]) == 1 + 14
    assert "(5.69 ± 6.10)" in md  # the paper's best 3D row beside ours
    for fig in ("qualitative.png", "training_curves.png", "per_electrode.png"):
        assert (root / "report" / "figures" / fig).stat().st_size > 1000
    # nothing left to do: a second run is a no-op
    r = run(["-n", "--config", f"paths={{results: {tmp_path}}}"])
    assert "Nothing to be done" in r.stdout + r.stderr
    # the report rebuilds from cached artifacts alone: deleting it reruns nothing else
    shutil.rmtree(root / "report")
    r = run(["-n", "--config", f"paths={{results: {tmp_path}}}"])
    stats = r.stdout.split("Job stats:")[1].split("total")[0]
    jobs = set(re.findall(r"^(\w+)\s+\d+\s*$", stats, flags=re.M))
    assert jobs == {"report", "all"}, r.stdout
