"""The cluster path for real: the shared study's DAG, in part, through Snakemake's SLURM executor and
``--profile workflow/profiles/slurm``, and the Hydra sweep through the submitit launcher, on a
throwaway one-node SLURM cluster (scripts/slurm_cluster.py) that these tests start and stop.

What is run through SLURM: one job of every rule that is not a local rule, for a one-run grid (the
test session's capture, its labels and dataset, one training, its evaluation, the montage; the light
rules run where Snakemake runs, as on a login node), then a training of another run killed with
``scancel`` and resumed, then two trainings of the grid as a submitit job array. The calibration and
train sessions' captures, the calibration, the annotations and the train session's labels and dataset
are the shared study's, linked: their jobs would repeat the local study's on one more core-minute, and
the test session's jobs run the same rules. The grid is cut to one run because the trainings already
run locally in the e2e test; every output is compared with that local run's.

Test-only settings, on the command line beside the real profile (which keeps its GPU and memory
requests; the test node offers them, see scripts/slurm_cluster.py): ``squeue`` for job states and no
account (the test cluster has no accounting, so no ``sacct``), a 1 s first status check instead of
40 s and every check after it 1 s after the last (tests/helpers/slurm_snakemake.py: the plugin's
back-off, 10 s more after each check that saw no job end, made Snakemake notice each of these jobs of
seconds 15-23 s after it ended), and the local run's thread count (experiment=tiny's ``grid.threads``,
1, in place of the profile's ``set-threads``; a thread count changes torch's sums in the last bits, and
the outputs are compared bit for bit); for the sweep, one CPU a task so that its two tasks run side by
side (the launcher asks 8, the test node has 8).
"""

import hashlib
import importlib.util
import json
import os
import shutil
import subprocess
import time

import numpy as np
import pandas as pd
import pytest
import torch

from tests.helpers import PYTHON, ROOT, STUDY_OVERRIDES, job_counts, snakemake, snakemake_cmd, snakemake_config

# one worker runs these and the e2e test that edits the checkout's code (test_snakemake), one after the
# other: a Snakemake start while a module is edited would see the edit
pytestmark = [pytest.mark.e2e, pytest.mark.xdist_group("checkout")]

_spec = importlib.util.spec_from_file_location("slurm_cluster", ROOT / "scripts" / "slurm_cluster.py")
slurm_cluster = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(slurm_cluster)

RUN = "densenet121-rgbd-2d"
ONE_RUN = ["grid.archs=[densenet121]", "grid.modalities=[rgbd]", "grid.targets=[2d]"]
NO_TRACKING = ["tracking.mlflow=false", "tracking.tensorboard=false"]  # the local study's tracking is tested apart
KILLED_RUN = "densenet121-rgb-2d"  # the scancel test's: neither the compared run nor the sweep's
KILLED_GRID = ["grid.archs=[densenet121]", "grid.modalities=[rgb]", "grid.targets=[2d]"]
KILLED_EPOCHS = 5
CLUSTER_ARGS = ["--profile", "workflow/profiles/slurm", "--slurm-status-command", "squeue", "--slurm-no-account",
                "--slurm-init-seconds-before-status-checks", "1",
                "--set-threads", "train=1", "evaluate=1"]
STEADY_POLLS = "tests.helpers.slurm_snakemake"  # Snakemake asking SLURM every second, not ever more seldom
LOCAL_RULES = {"all", "annotate", "manual", "calibrate", "label_quality", "report", "track"}  # Snakefile: localrules


@pytest.fixture(scope="module")
def slurm(tmp_path_factory):
    """A running one-node SLURM cluster: the environment its clients need. Stopped afterwards, and
    none of its daemons is left running."""
    why = slurm_cluster.unavailable()
    if why:
        pytest.skip(why)
    d = tmp_path_factory.mktemp("slurm")
    try:
        slurm_cluster.start(d)
        yield slurm_cluster.env_of(d)
    finally:
        pids = [slurm_cluster._pid(d, n) for n in slurm_cluster.DAEMONS]
        slurm_cluster.stop(d)
        left = [p for p in pids if p and slurm_cluster._alive(p)]
        assert not left, f"daemons of the test cluster still running: {left}"


def slurm_jobs(env) -> list[dict]:
    """Every job the cluster has seen (finished ones too, for MinJobAge): id, state, Snakemake's rule."""
    out = subprocess.run(["squeue", "--states=all", "-h", "-o", "%i|%T|%k"], env=env, capture_output=True,
                         text=True, check=True).stdout
    jobs = []
    for line in out.splitlines():
        jid, state, comment = line.split("|", 2)
        rule = comment.removeprefix("rule_").split("_wildcards_")[0] if comment.startswith("rule_") else None
        jobs.append({"id": jid, "state": state, "rule": rule, "comment": comment})
    return jobs


# a job's states that do not change any more (squeue's long names)
FINAL_STATES = {"COMPLETED", "FAILED", "CANCELLED", "TIMEOUT", "NODE_FAIL", "OUT_OF_MEMORY", "PREEMPTED",
                "BOOT_FAIL", "DEADLINE"}


def jobs_when_ended(env, ids: set[str], hang_guard_s: float = 300.0) -> list[dict]:
    """The jobs ``ids`` once each has ended. A job array's task writes its result before its job ends
    (the launcher may return while the task is still RUNNING or COMPLETING), so the event waited for is
    SLURM's own state; the guard only keeps a hung cluster from hanging the test run."""
    give_up = time.monotonic() + hang_guard_s
    while True:
        jobs = [j for j in slurm_jobs(env) if j["id"] in ids]
        if len(jobs) == len(ids) and all(j["state"] in FINAL_STATES for j in jobs):
            return jobs
        assert time.monotonic() < give_up, f"SLURM jobs not ended after {hang_guard_s:g} s: {jobs}"
        time.sleep(0.2)


def files_digest(folder, pattern="*.png") -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.glob(pattern))}


def assert_same_weights(a_path, b_path):
    from eegexp.artifacts.runs import read_model

    a, b = read_model(a_path)["state_dict"], read_model(b_path)["state_dict"]
    assert a.keys() == b.keys()
    worst = max((a[k].double() - b[k].double()).abs().max().item() for k in a if a[k].is_floating_point())
    assert worst == 0.0, f"{a_path} and {b_path} differ by up to {worst}"


# what the cluster study takes from the shared study, linked (relative to the experiment's folder)
LINKED = ["capture/calib", "capture/train", "calibration", "annotations", "labels/train.parquet",
          "labels/train.registration.csv", "dataset/train"]


def link_shared(shared, mine):
    """The shared study's files of :data:`LINKED` hard-linked into ``mine`` (no copy, nothing recomputed)."""
    for rel in LINKED:
        src, dst = shared / rel, mine / rel
        dst.parent.mkdir(parents=True, exist_ok=True)
        if src.is_dir():
            shutil.copytree(src, dst, copy_function=os.link)
        else:
            os.link(src, dst)


@pytest.fixture(scope="module")
def cluster_study(slurm, study, tmp_path_factory):
    """The shared study's overrides, a one-run grid, run through the SLURM profile on the shared study's
    calibration and train session (:data:`LINKED`), while the other test worker trains the local study it
    is compared with. Returns (results, its --config arguments, the planned jobs, the jobs the cluster ran
    for it)."""
    results = tmp_path_factory.mktemp("cluster")
    link_shared(study[0], results / "tiny")
    config = ["--config", f"paths={{results: {results}}}", *snakemake_config([*STUDY_OVERRIDES, *ONE_RUN, *NO_TRACKING])]
    planned = job_counts(snakemake(["-n", *CLUSTER_ARGS, *config], env=slurm).stdout)
    r = snakemake([*CLUSTER_ARGS, *config], module=STEADY_POLLS, env=slurm)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-4000:]
    return results, config, planned, slurm_jobs(slurm)


def test_a_training_killed_by_scancel_resumes_from_last_pt_when_rerun(slurm, cluster_study):
    """A training of another run of the grid (RGB, 5 epochs) on the cluster study's datasets, cancelled
    after its first epoch: the workflow fails, and last.pt (not a declared output, so Snakemake keeps it) holds the
    finished epochs; rerun, the training continues after the last of them, with the epochs before kept
    as they were. It comes first: it needs no local training, so it runs while the other test worker
    trains the study the next tests compare with. The training's SLURM job is found while its first
    epoch runs, so the cancel follows the epoch at once; four epochs more would have to finish before
    it lands for the test to miss (three epochs had once finished while squeue was asked, at 3)."""
    results, config, _, _ = cluster_study
    run_dir = results / "tiny" / "runs" / KILLED_RUN
    longer = [*config[:2], *snakemake_config([*STUDY_OVERRIDES, *KILLED_GRID, f"train.epochs={KILLED_EPOCHS}"])]
    target = ["--", str(run_dir / "model.pt")]
    shutil.rmtree(run_dir, ignore_errors=True)  # so that only the new training's files are waited for
    proc = subprocess.Popen(snakemake_cmd([*CLUSTER_ARGS, "--retries", "0", *longer, *target], STEADY_POLLS),
                            cwd=ROOT, env=slurm, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    hist = run_dir / "history.csv"
    job, cancelled, looks = None, False, 0
    while proc.poll() is None:  # the event: an epoch of the new training written
        if job is None and looks % 10 == 0:  # its SLURM job, asked for every 10th look until it runs
            job = next((j for j in slurm_jobs(slurm) if j["rule"] == "train" and j["state"] == "RUNNING"), None)
        looks += 1
        if job is not None and hist.exists() and len(pd.read_csv(hist)) >= 1 and torch.load(
                run_dir / "last.pt", weights_only=True)["epoch"] >= 1:
            subprocess.run(["scancel", job["id"]], env=slurm, check=True)
            cancelled = True
            break
        time.sleep(0.05)
    out = proc.communicate()[0]
    assert cancelled, "the training ended before it could be cancelled:\n" + out[-3000:]
    assert proc.returncode != 0, out[-3000:]
    ck = torch.load(run_dir / "last.pt", weights_only=True)
    done, kept = ck["epoch"], pd.DataFrame(ck["history"])  # what the rerun is to continue from
    assert 1 <= done < KILLED_EPOCHS, done
    # Snakemake removed the failed job's declared outputs (model.pt, history.csv); last.pt is not one
    assert not (run_dir / "model.pt").exists() and not hist.exists()
    assert {j["state"] for j in slurm_jobs(slurm) if j["id"] == job["id"]} == {"CANCELLED"}

    r = snakemake([*CLUSTER_ARGS, *longer, *target], module=STEADY_POLLS, env=slurm)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    log = (results / "tiny" / "logs" / f"train.{KILLED_RUN}.log").read_text()
    assert f"after epoch {done}" in log, log[-2000:]
    h = pd.read_csv(hist)
    assert h["epoch"].tolist() == list(range(1, KILLED_EPOCHS + 1))
    pd.testing.assert_frame_equal(h.iloc[: len(kept)], kept[h.columns], check_dtype=False)  # kept as they were
    assert np.isfinite(h["val_loss"]).all()


def test_the_study_runs_through_the_slurm_profile_as_it_runs_here(slurm, cluster_study, trained_study):
    (results, config, planned, jobs), (local, _) = cluster_study, trained_study
    root = results / "tiny"

    # every rule that is not a local rule ran as a SLURM job, once a job, and every job completed
    ran = pd.Series([j["rule"] for j in jobs]).value_counts().to_dict()
    assert ran == {k: v for k, v in planned.items() if k not in LOCAL_RULES}, (ran, planned)
    assert {j["state"] for j in jobs} == {"COMPLETED"}, jobs
    assert ran == dict.fromkeys(["capture", "labels", "dataset", "train", "evaluate", "localize"], 1), ran
    assert "track" not in planned  # tracking off: no track job in the DAG
    # the linked files were read, not made again (Snakemake would have replaced them with new files)
    for rel in ("capture/train/frames.csv", "calibration/handeye.json", "dataset/train/meta.json"):
        assert (root / rel).stat().st_ino == (local / rel).stat().st_ino, rel

    # the outputs are those of the local run: the same frames, labels, datasets, weights, errors
    a, b = root / "capture" / "test", local / "capture" / "test"
    pd.testing.assert_frame_equal(pd.read_csv(a / "frames.csv"), pd.read_csv(b / "frames.csv"))
    assert files_digest(a / "frames") == files_digest(b / "frames")
    pd.testing.assert_frame_equal(pd.read_parquet(root / "labels" / "test.parquet"),
                                  pd.read_parquet(local / "labels" / "test.parquet"))
    assert files_digest(root / "dataset" / "test", "*.npy") == files_digest(local / "dataset" / "test", "*.npy")
    assert_same_weights(root / "runs" / RUN / "model.pt", local / "runs" / RUN / "model.pt")
    ma, mb = (json.loads((x / "runs" / RUN / "metrics.json").read_text()) for x in (root, local))
    for ref in ("generated", "manual"):
        assert ma[ref] == mb[ref]
    pd.testing.assert_frame_equal(pd.read_parquet(root / "runs" / RUN / "predictions.parquet"),
                                  pd.read_parquet(local / "runs" / RUN / "predictions.parquet"))
    assert (root / "report" / "table1.md").read_text().count("\n| ") >= 2

    # and nothing is left to do
    r = snakemake(["-n", *CLUSTER_ARGS, *config], env=slurm)
    assert "Nothing to be done" in r.stdout + r.stderr, r.stdout[-2000:]


def test_the_sweep_submits_a_job_array_into_the_same_run_folders(slurm, cluster_study, trained_study):
    """``python -m eegexp train -m ... hydra/launcher=eegexp_slurm``: two runs of the tiny grid as one
    SLURM job array, written where Snakemake writes them, equal to the local runs."""
    (results, _, _, _), (local, _) = cluster_study, trained_study
    before = {j["id"] for j in slurm_jobs(slurm)}
    args = [PYTHON, "-m", "eegexp", "train", "-m", f"paths.results={results}", *STUDY_OVERRIDES,
            "hydra/launcher=eegexp_slurm", "hydra.launcher.cpus_per_task=1",  # both tasks at once on 2 cores
            "model=densenet121", "modality=d", "target=2d,3d",
            f"train.dataset_dir={results / 'tiny' / 'dataset' / 'train'}"]
    # the job array's tasks inherit this environment (sbatch --export=ALL): the local runs' one thread
    r = subprocess.run(args, cwd=ROOT, env={**slurm, "OMP_NUM_THREADS": "1"}, capture_output=True, text=True)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-3000:]
    new = [j for j in slurm_jobs(slurm) if j["id"] not in before]
    assert len(new) == 2 and all("_" in j["id"] for j in new), new  # array tasks: <array id>_<task>
    new = jobs_when_ended(slurm, {j["id"] for j in new})
    assert len({j["id"].split("_")[0] for j in new}) == 1, new  # one array
    assert {j["state"] for j in new} == {"COMPLETED"}, new
    for run in ("densenet121-d-2d", "densenet121-d-3d"):
        assert_same_weights(results / "tiny" / "runs" / run / "model.pt", local / "runs" / run / "model.pt")


def test_an_optuna_search_submits_each_batch_of_trials_as_a_job_array(slurm, cluster_study):
    """``hydra/sweeper=eegexp_optuna hydra/launcher=eegexp_slurm``: a batch of two trials (``n_jobs``) is one
    SLURM job array; each trial returns its validation loss from its task, and Optuna's best value is the
    lower of the two trials'."""
    import yaml

    results = cluster_study[0]
    before = {j["id"] for j in slurm_jobs(slurm)}
    args = [PYTHON, "-m", "eegexp", "train", "-m", f"paths.results={results}", *STUDY_OVERRIDES, "experiment_name=optuna",
            "hydra/launcher=eegexp_slurm", "hydra.launcher.cpus_per_task=1", "hydra/sweeper=eegexp_optuna",
            "hydra.sweeper.n_trials=2", "hydra.sweeper.n_jobs=2", "model=densenet121", "modality=d", "target=2d",
            "train.epochs=1", f"train.dataset_dir={results / 'tiny' / 'dataset' / 'train'}"]
    r = subprocess.run(args, cwd=ROOT, env={**slurm, "OMP_NUM_THREADS": "1"}, capture_output=True, text=True)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-3000:]
    new = jobs_when_ended(slurm, {j["id"] for j in slurm_jobs(slurm) if j["id"] not in before})
    assert len(new) == 2 and len({j["id"].split("_")[0] for j in new}) == 1, new  # one array of two tasks
    assert {j["state"] for j in new} == {"COMPLETED"}, new
    sweep = results / "optuna" / "multirun" / "train"
    losses = [json.loads((sweep / str(k) / "densenet121-d-2d" / "train.json").read_text())["best_val_loss"] for k in (0, 1)]
    best = yaml.safe_load((sweep / "optimization_results.yaml").read_text())
    assert best["best_value"] == pytest.approx(min(losses), rel=1e-12), (best, losses)
