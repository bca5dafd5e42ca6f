"""The tiny experiment through snakemake itself, plus the workflow's dry run and lint."""

import json
import os
import re
import shutil
import subprocess
import time
import warnings

import numpy as np
import pandas as pd
import pytest

from tests.helpers import (
    PYTHON,
    ROOT,
    STUDY_FRAMES,
    STUDY_OVERRIDES,
    STUDY_RUNS,
    browser_unavailable,
    job_counts,
    launch_chromium,
    snakemake,
    snakemake_config,
)

run = snakemake  # python -m snakemake ARGS in the checkout (tests.helpers)


@pytest.mark.xdist_group("checkout")  # not beside test_tiny_experiment's edit of the config code: a cache miss
def test_dry_run_prints_the_dag(dry_results):
    r = run(["-n", "--config", f"paths={{results: {dry_results}}}"])
    assert r.returncode == 0, r.stderr
    assert "capture" in r.stdout and "calibrate" in r.stdout and "total" in r.stdout
    # with the cache current, the start composes nothing: Hydra is not even imported
    r = run(["-n", "--config", f"paths={{results: {dry_results}}}"], env={**os.environ, "PYTHONPROFILEIMPORTTIME": "1"})
    assert r.returncode == 0 and "Job stats:" in r.stdout, r.stderr[-2000:]
    imported = {line.split("|")[-1].strip() for line in r.stderr.splitlines() if line.startswith("import time:")}
    assert "eegexp.stages" in imported and "omegaconf" in imported
    assert not {m for m in imported if m.split(".")[0] == "hydra"}, sorted(m for m in imported if "hydra" in m)


def test_dry_run_plans_the_paper_experiment(dry_results):
    r = run(["-n", "--config", "experiment=paper", f"paths={{results: {dry_results}}}"])
    assert r.returncode == 0, r.stderr
    assert f"{dry_results}/paper/capture/train/frames.csv" in r.stdout


def test_lint_is_clean():
    r = run(["--lint"])
    assert r.returncode == 0, r.stdout + r.stderr


def test_bad_override_fails_before_any_job(tmp_path):
    r = run(["-n", "--config", "capture={sessions: {test: {n_frames: -1}}}", f"paths={{results: {tmp_path}}}"])
    assert r.returncode != 0
    assert "capture.sessions.test.n_frames: -1 must be >= 1" in r.stdout + r.stderr


@pytest.mark.e2e
@pytest.mark.xdist_group("checkout")  # it edits modules of the checkout: on the worker of the SLURM tests
def test_tiny_experiment_runs_through_snakemake(trained_study):
    """The shared study's whole DAG, run by Snakemake (the first half for the ``study`` fixture, the
    8 trainings, their evaluations and the report for ``trained_study``); then the cache's promises."""
    root, _ = trained_study
    tmp_path = root.parent
    study_config = snakemake_config(STUDY_OVERRIDES)
    config = [f"paths={{results: {tmp_path}}}", *study_config]
    for session, n in STUDY_FRAMES.items():
        frames = pd.read_csv(root / "capture" / session / "frames.csv")
        assert len(frames) == n
        assert (root / "capture" / session / "frames" / f"{n - 1:06d}_depth.png").exists()
        bench = pd.read_csv(root / "benchmarks" / f"capture.{session}.tsv", sep="\t")
        assert bench["s"].iloc[0] > 0
        assert f"captured {n} frames" in (root / "logs" / f"capture.{session}.log").read_text()
    from eegexp.artifacts.calibration import read_handeye

    T_a, T_b = read_handeye(root / "calibration" / "handeye.json")  # checked on read: finite, rigid
    truth = json.loads((root / "capture" / "calib" / "truth" / "static.json").read_text())
    from eegexp.core import geometry as geo

    dt, dr = geo.pose_distance(T_a, np.array(truth["T_R_K"]))
    assert dt < 25.0 and dr < 2.0, (dt, dr)  # the camera where the simulator put it (14 frames, noisy)
    rep = pd.read_csv(root / "calibration" / "report.csv")
    assert set(rep["method"]) == {"qr24", "qr24_refine", "shah", "li"}
    assert pd.read_csv(root / "benchmarks" / "calibrate.tsv", sep="\t")["s"].iloc[0] > 0
    for session in ("train", "test"):
        assert pd.read_parquet(root / "labels" / f"{session}.parquet")["frame"].nunique() == STUDY_FRAMES[session]
    q = pd.read_csv(root / "labels" / "quality.csv")
    assert set(q["reference"]) >= {"manual", "truth"}
    runs = sorted(p.name for p in (root / "runs").iterdir() if (p / "model.pt").exists())
    assert len(runs) == STUDY_RUNS and "seresnext50-rgbd-3d" in runs
    hist = pd.read_csv(root / "runs" / "densenet121-d-2d" / "history.csv")
    assert len(hist) == 2 and hist["val_loss"].notna().all()
    metrics = json.loads((root / "runs" / "seresnext50-d-3d" / "metrics.json").read_text())
    assert metrics["generated"]["mae"] > 0 and metrics["manual"]["mae"] > 0 and metrics["latency_ms"]["cpu"] > 0
    # and against the simulator's truth, a 2D run's in pixels: its predictions against truth/electrodes.csv
    m2d = json.loads((root / "runs" / "densenet121-d-2d" / "metrics.json").read_text())
    both = pd.read_parquet(root / "runs" / "densenet121-d-2d" / "predictions.parquet").merge(
        pd.read_csv(root / "capture" / "test" / "truth" / "electrodes.csv"), on=["frame", "electrode"],
        suffixes=("", "_true"))
    assert len(both) == STUDY_FRAMES["test"] * len(m2d["truth"]["per_electrode"])
    mae = np.abs(both[["u", "v"]].to_numpy() - both[["u_true", "v_true"]].to_numpy()).mean()
    assert m2d["truth"]["mae"] == pytest.approx(mae) and m2d["truth"]["mae"] != m2d["generated"]["mae"]
    montage = json.loads((root / "localize" / "train" / "montage.json").read_text())  # from the generated labels
    assert montage["registered"] >= 9 and montage["source"] == "labels" and "montage-dig.fif" in montage["files"]
    assert json.loads((root / "localize" / "train" / "accuracy.json").read_text())["electrodes"]["mean"] < 6.0
    # the trainings and evaluations were forked from the run's prefork servers (eegexp/prefork.py), each
    # ending well, and the servers refused none of them
    served = (root / "logs" / "prefork.log").read_text()
    starts, ends = re.findall(r"job \d+: (\S+)", served), re.findall(r"job \d+ ended: ([^;]*)", served)
    forked = {stage: starts.count(stage) for stage in ("train", "evaluate")}
    assert sum(forked.values()) >= STUDY_RUNS and set(ends) == {"exit 0"} and len(ends) == len(starts), served
    refused = [p.name for stage in forked for p in (root / "logs").glob(f"{stage}.*.log")
               if "starts a process of its own" in p.read_text()]
    assert not refused, refused
    # the first run's two servers (captures; annotations, labels, datasets: no stage of theirs runs torch)
    # imported none of it; the second run's, whose trainings run it, imported it first
    servers = re.findall(r"\[threads-\d+\]: \d+ modules imported( \(torch first\))? in", served)
    assert servers[:2] == ["", ""] and " (torch first)" in servers[2:], served
    md = (root / "report" / "table1.md").read_text()
    assert len([ln for ln in md.splitlines() if ln.startswith("| ")]) == 1 + STUDY_RUNS + 2  # the paper's two rows
    assert "(5.69 ± 6.10)" in md  # the paper's best 3D row beside ours
    for fig in ("qualitative.png", "training_curves.png", "per_electrode.png"):
        assert (root / "report" / "figures" / fig).stat().st_size > 1000
    assert md.startswith("**A pipeline check, not accuracy: the models were trained 2 epochs on 12 frames at 0.25x")
    # nothing left to do: a second run is a no-op, whatever the spelling of the same config
    paths = f"paths={{results: {tmp_path}}}"
    for spelling in ([paths], ["experiment=tiny", paths], [paths, "seed=0", "experiment=tiny"]):
        r = run(["-n", "--config", *spelling, *snakemake_config(STUDY_OVERRIDES[::-1])])
        assert "Nothing to be done" in r.stdout + r.stderr, (spelling, r.stdout[-2000:])
    # an edit to code every stage imports reruns every job; an edit to the report's code only the report;
    # an edit to the config's checks (a new key, a new choice) none: the values a job reads are its digest's
    assert planned_after_edit(ROOT / "eegexp" / "core" / "errors.py", *config) == ALL_JOBS
    assert planned_after_edit(ROOT / "eegexp" / "reporting" / "tables.py", *config) == {"report": 1, "track": 1, "all": 1}
    assert planned_after_edit(ROOT / "eegexp" / "config" / "schema.py", *config) == {}
    # the report rebuilds from cached artifacts alone: deleting it reruns nothing else
    shutil.rmtree(root / "report")
    assert job_counts(run(["-n", "--config", *config]).stdout) == {"report": 1, "track": 1, "all": 1}
    t0 = time.perf_counter()
    r = run(["--cores", "2", "--config", *config])
    assert r.returncode == 0, r.stderr[-3000:]
    print(f"report rebuilt from cached artifacts in {time.perf_counter() - t0:.1f} s (snakemake included)")
    assert len([ln for ln in (root / "report" / "table1.md").read_text().splitlines() if ln.startswith("| ")]) == 1 + STUDY_RUNS + 2
    check_html_report(tmp_path, config)


ALL_JOBS = {"capture": 3, "calibrate": 1, "annotate": 1, "manual": 1, "labels": 2, "label_quality": 1, "dataset": 2,
            "train": STUDY_RUNS, "evaluate": STUDY_RUNS, "report": 1, "track": 1, "localize": 1, "all": 1}


def planned_after_edit(path, *config) -> dict[str, int]:
    """The jobs a dry run plans once the module ``path`` is edited (a comment line added), with the
    file put back as it was afterwards, content and time. The dry run is a process of its own: the warm
    Snakemake imported the module as it was, and its runs after this one find it so again."""
    st, text = path.stat(), path.read_bytes()
    try:
        path.write_bytes(text + b"\n# an edit\n")
        r = run(["-n", "--config", *config], warm=False)
    finally:
        path.write_bytes(text)
        os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert r.returncode == 0, r.stderr[-2000:]
    return {} if "Nothing to be done" in r.stdout + r.stderr else job_counts(r.stdout)


def check_html_report(results, config):
    """``snakemake --report`` builds the results page; in a real browser, Table 1 shows its rows (its
    runs' and the paper's two, under the note that it is a pipeline check) and every figure is an image that loaded."""
    page_file = results / "report.html"
    r = run(["--report", str(page_file), "--config", *config])
    assert r.returncode == 0, r.stderr[-3000:]
    assert page_file.stat().st_size > 100_000
    why = browser_unavailable()
    if why:
        warnings.warn(f"HTML report not opened in a browser: {why}", stacklevel=2)
        return
    with launch_chromium() as b:
        page = b.new_page(viewport={"width": 1400, "height": 1000})
        page.goto(page_file.as_uri())
        page.get_by_text("Table 1", exact=True).first.click()
        page.locator("tbody tr", has_text="table1.html").locator("a").first.click()
        frame = page.frame_locator("iframe")
        assert frame.locator("tr").count() == 2 + STUDY_RUNS + 2  # two header rows
        assert "(5.69 ± 6.10)" in frame.locator("body").inner_text()
        assert frame.locator("p.note").inner_text().startswith("A pipeline check, not accuracy")
        page.get_by_text("Results", exact=True).first.click()
        page.get_by_text("Figures", exact=True).first.click()
        names = page.locator("tbody tr td:first-child").all_inner_texts()
        assert sorted(n.rsplit("/", 1)[-1] for n in names) == ["per_electrode.png", "qualitative.png",
                                                                "training_curves.png"]
        for name in names:
            page.locator("tbody tr", has_text=name).locator("a").first.click()
            img = page.locator("img[src^='data:image/png']").last
            img.wait_for()
            assert img.evaluate("i => i.complete && i.naturalWidth") > 500, name


def test_slurm_profile_plans_the_grid(dry_results):
    """The SLURM profile (Snakemake's slurm executor plugin) plans the paper's grid; no cluster needed
    for a dry run. Each training job asks for one GPU and the profile's memory and time."""
    pytest.importorskip("snakemake_executor_plugin_slurm", reason="pip install -e '.[cluster]'")
    r = run(["-n", "--profile", "workflow/profiles/slurm", "--config", "experiment=paper",
             f"paths={{results: {dry_results}}}"])
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert "Using profile workflow/profiles/slurm" in r.stdout + r.stderr
    stats = r.stdout.split("Job stats:")[1].split("total")[0]
    counts = dict(re.findall(r"^(\w+)\s+(\d+)\s*$", stats, flags=re.M))
    assert counts["train"] == "12" and counts["evaluate"] == "12" and counts["capture"] == "3"
    train_jobs = [blk for blk in r.stdout.split("rule train:")[1:]]
    assert len(train_jobs) == 12
    for blk in train_jobs:
        res = blk.split("resources:")[1].splitlines()[0]
        assert "gpu=1" in res and "mem_mb=32000" in res and "runtime=720" in res and "cpus_per_task=8" in res


def test_planned_outputs_are_exactly_the_layouts_paths(dry_results):
    """Every file the Snakefile plans for experiment=tiny (the default) is a path of ``Layout``, and every
    path of the study's Layout is planned: the rules take their paths from one place."""
    from eegexp.artifacts.layout import Layout
    from eegexp.config.composition import compose

    r = run(["--summary", "--config", f"paths={{results: {dry_results}}}"])
    assert r.returncode == 0, r.stderr[-2000:]
    planned = {line.split("\t")[0] for line in r.stdout.splitlines()[1:] if line.strip()}
    g = compose(["experiment=tiny", f"paths.results={dry_results}"]).grid
    runs = [f"{a}-{m}-{t}" for a in g.archs for m in g.modalities for t in g.targets]
    assert planned == {str(p) for p in Layout(dry_results / "tiny").study_outputs(runs, localize=("train",), tracking=True)}
    # the labels beyond the paper add the phantom stage, and nothing else
    r = run(["--summary", "--config", "experiment=refined", f"paths={{results: {dry_results}}}"])
    assert r.returncode == 0, r.stderr[-2000:]
    planned = {line.split("\t")[0] for line in r.stdout.splitlines()[1:] if line.strip()}
    g = compose(["experiment=refined", f"paths.results={dry_results}"]).grid
    runs = [f"{a}-{m}-{t}" for a in g.archs for m in g.modalities for t in g.targets]
    assert planned == {str(p) for p in Layout(dry_results / "refined").study_outputs(runs, phantom=True,
                                                                                    localize=("test",), tracking=True)}


# a shifted domain beside the shared study: a subject's colours filmed by a RealSense D435 at the Kinect's place,
# one session whose manual labels adapt the grid's run and one whose frames test it. New sessions come from an
# experiment file (an override cannot add one): this one, written into the checkout's conf/ for the test
SHIFTED = "target: head, orientation_limits_deg: [20, 20, 30], domains: [colors, camera]"
ADAPT_EXPERIMENT = f"""# @package _global_
defaults:
  - tiny
  - override /domains: subject
capture:
  sessions:
    subject: {{n_frames: 6, {SHIFTED}}}
    subject_test: {{n_frames: 4, {SHIFTED}}}
dataset:
  splits:
    subject: {{sessions: [subject_test]}}
adapt:
  sessions: {{subject: subject}}
  ks: [4]
  method: {{epochs: 2}}
"""


@pytest.mark.e2e
@pytest.mark.xdist_group("checkout")  # it adds a file to the checkout's conf/; a copy of the study
def test_the_adapt_rule_runs_through_snakemake(trained_study, tmp_path):
    """The grid's run adapted to a shifted session's manual labels and evaluated on another session of the
    domain, by Snakemake, beside a copy of the shared study (its files linked)."""
    root, _ = trained_study
    results = tmp_path / "results"
    mine, run_name = results / "tiny", "densenet121-rgbd-3d"
    shutil.copytree(root, mine, copy_function=os.link,
                    ignore=shutil.ignore_patterns("runs", "report", "localize", "multirun", "adapt"))
    shutil.copytree(root / "runs" / run_name, mine / "runs" / run_name, copy_function=os.link)
    experiment = ROOT / "conf" / "experiment" / "e2e_adapt_test.yaml"
    experiment.write_text(ADAPT_EXPERIMENT)
    try:
        _adapt_through_snakemake(mine, results, run_name)
    finally:
        experiment.unlink()


def _adapt_through_snakemake(mine, results, run_name):
    config = ["--config", "experiment=e2e_adapt_test", f"paths={{results: {results}}}",
              *snakemake_config(STUDY_OVERRIDES)]
    adapted = mine / "adapt" / "subject" / run_name
    targets = [str(adapted / v / "metrics.subject.json") for v in ("adapted-k4", "scratch-k4", "reference-kall")]
    r = run(["-n", *config, "--", *targets])
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert job_counts(r.stdout) == {"capture": 2, "manual_session": 1, "labels": 2, "dataset": 1, "adapt": 3,
                                    "evaluate_adapted": 3}, r.stdout[-3000:]
    r = run(["--cores", "2", *config, "--", targets[0]])
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    summary = json.loads((adapted / "adapted-k4" / "train.json").read_text())
    manual = pd.read_csv(mine / "annotations" / "subject" / "manual.csv")
    frames = summary["frames_trained"] + summary["frames_validated"]
    assert summary["adapt"]["session"] == "subject" and len(frames) == 4 and set(frames) <= set(manual["frame"])
    meta = json.loads((mine / "dataset" / "subject" / "meta.json").read_text())
    train_meta = json.loads((mine / "dataset" / "train" / "meta.json").read_text())
    # tested on the other session's frames, cropped where the train split's window lies in the D435's images
    assert meta["session"] == "subject_test" and meta["input_size"] == train_meta["input_size"]
    assert meta["depth_camera"]["width"] == 848 and meta["camera_transfer"]["scale"][0] == pytest.approx(426 / 365.5)
    metrics = json.loads((adapted / "adapted-k4" / "metrics.subject.json").read_text())
    assert metrics["split"] == "subject" and np.isfinite(metrics["generated"]["mae"])
    # and against the simulator's truth: the predictions' error from the test session's truth/electrodes.csv
    pred = pd.read_parquet(adapted / "adapted-k4" / "predictions.subject.parquet")
    truth = pd.read_csv(mine / "capture" / "subject_test" / "truth" / "electrodes.csv")
    both = pred.merge(truth, on=["frame", "electrode"], suffixes=("", "_true"))  # the electrodes, not the fiducials
    assert len(both) == 4 * len(metrics["generated"]["per_electrode"])
    xyz = ["x", "y", "z"]
    mae = np.abs(both[xyz].to_numpy() - both[[f"{c}_true" for c in xyz]].to_numpy()).mean()
    assert metrics["truth"]["mae"] == pytest.approx(mae) and metrics["truth"]["mae"] != metrics["generated"]["mae"]
    r = run(["-n", *config, "--", targets[0]])
    assert r.returncode == 0 and "Nothing to be done" in r.stdout, r.stdout[-3000:]
    # the report's adaptation block: each error against the generated labels and against the truth
    r = subprocess.run([PYTHON, "-m", "eegexp", "report", "experiment=e2e_adapt_test", f"paths.results={results}",
                        *STUDY_OVERRIDES, "report.allow_missing=true", f"out_dir={results / 'report'}"], cwd=ROOT,
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-3000:]
    curves = pd.read_csv(results / "report" / "adapt.csv").set_index(["against", "variant"])
    assert curves.loc[("truth", "adapted-k4"), "mae"] == pytest.approx(metrics["truth"]["mae"])
    assert curves.loc[("generated", "adapted-k4"), "mae"] == pytest.approx(metrics["generated"]["mae"])
    md = (results / "report" / "adapt.md").read_text()
    assert md.index("## Against the simulator's true electrodes") < md.index("## Against the generated labels")
