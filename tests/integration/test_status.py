"""``eegexp status``: where a study stands, from its files alone, as a person watching a study that runs
elsewhere would ask."""

import shutil
import subprocess

from tests.helpers import PYTHON, ROOT


def status(*args):
    return subprocess.run([PYTHON, "-m", "eegexp", "status", *map(str, args)], cwd=ROOT, capture_output=True, text=True)


def test_a_finished_study_is_all_done(trained_study):
    root, _ = trained_study
    r = status(root, "--watch", "0.1")  # done: --watch returns at once
    assert r.returncode == 0, r.stderr
    head = r.stdout.splitlines()[0]
    # 3 captures, calibrate, annotate, manual, 2 labels, label_quality, 2 datasets, 8 x (train, evaluate), report,
    # its tracking, the montage of the train session
    assert head == f"study {root} (experiment tiny): 30 of 30 jobs done, 0 running, 0 failed, 0 waiting", head
    assert ["capture", "calib", "done", "14", "of", "14", "frames"] in [ln.split() for ln in r.stdout.splitlines()]
    assert "\x1b" not in r.stdout  # not a terminal: no control characters
    assert ["train", "done", "(8)"] in [ln.split() for ln in r.stdout.splitlines()]


def test_a_study_midway_shows_what_runs_what_failed_and_what_waits(trained_study, tmp_path):
    """The trained study as it was while its grid trained: one training in its second epoch (history.csv of
    one epoch, the progress bar's last update in its log), one failed, the rest not started."""
    root, _ = trained_study
    mid = tmp_path / "tiny"
    shutil.copytree(root, mid, ignore=shutil.ignore_patterns("runs", "report", "localize", "tracking", "multirun"))
    for log in (mid / "logs").glob("*"):
        if log.name.startswith(("train.", "evaluate.", "report", "track", "localize")):
            log.unlink()
    running, failed = "densenet121-d-2d", "seresnext50-d-3d"
    (mid / "runs" / running).mkdir(parents=True)
    (mid / "runs" / running / "history.csv").write_text(
        (root / "runs" / running / "history.csv").read_text().splitlines()[0] + "\n"
        + (root / "runs" / running / "history.csv").read_text().splitlines()[1] + "\n")
    bar = f"train {running}:  50%|#####     | 3/6 [00:02<00:02,  1.4step/s, epoch=2, loss=0.9312]"
    (mid / "logs" / f"train.{running}.log").write_text(f"starting\n{bar[:30]}\r{bar}")
    (mid / "logs" / f"train.{failed}.log").write_text("eegexp train: error: the loss is nan\n")
    r = status(mid)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[0] == f"study {mid} (experiment tiny): 11 of 30 jobs done, 1 running, 1 failed, 17 waiting", lines[0]
    row = next(ln for ln in lines if ln.startswith(f"  train {running}"))
    assert row.split()[2] == "running" and row.endswith(f"epoch 1 of 2; {bar}"), row
    assert next(ln for ln in lines if ln.startswith(f"  train {failed}")).split()[2] == "failed"
    assert next(ln for ln in lines if ln.startswith("  report")).split()[1] == "waiting"


def test_a_folder_that_is_not_a_study_is_one_line(tmp_path):
    r = status(tmp_path)
    assert r.returncode == 1 and r.stderr.strip().startswith(f"eegexp status: error: {tmp_path}: no composed config")
