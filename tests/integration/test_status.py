"""``eegexp status``: where a study stands, from its files alone, as a person watching a study that runs
elsewhere would ask."""

import re
import shutil
import subprocess

import pytest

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
    """The trained study as it was while its grid trained (:func:`midway`)."""
    root, _ = trained_study
    mid, running, bar = midway(root, tmp_path)
    failed = "seresnext50-d-3d"
    r = status(mid)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[0] == f"study {mid} (experiment tiny): 11 of 30 jobs done, 1 running, 1 failed, 17 waiting", lines[0]
    row = next(ln for ln in lines if ln.startswith(f"  train {running}"))
    assert row.split()[2] == "running" and row.endswith(f"epoch 1 of 2; {bar}"), row
    assert next(ln for ln in lines if ln.startswith(f"  train {failed}")).split()[2] == "failed"
    assert next(ln for ln in lines if ln.startswith("  report")).split()[1] == "waiting"


def midway(root, tmp_path):
    """A copy of the trained study as it was while its grid trained: one training in its second epoch
    (history.csv of one epoch, the progress bar's last update in its log), one failed, the rest not started.
    Returns (the copy, the running run, its bar)."""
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
    return mid, running, bar


def test_a_folder_that_is_not_a_study_is_one_line(tmp_path):
    r = status(tmp_path)
    assert r.returncode == 1 and r.stderr.strip().startswith(f"eegexp status: error: {tmp_path}: no composed config")


def test_how_often_the_console_shows_progress():
    from eegexp.core.errors import ArtifactError
    from eegexp.stages.status import PROGRESS_ENV, progress_every

    assert progress_every({}, terminal=True) == 10.0
    assert progress_every({}, terminal=False) is None  # CI, a cluster job: the jobs' logs hold their progress
    assert progress_every({PROGRESS_ENV: "2.5"}, terminal=False) == 2.5
    assert progress_every({PROGRESS_ENV: "0"}, terminal=True) is None
    for bad in ("soon", "-1"):
        with pytest.raises(ArtifactError, match=rf"^EEGEXP_PROGRESS='{bad}': "):
            progress_every({PROGRESS_ENV: bad}, terminal=True)


def test_the_running_jobs_block_shows_each_ones_progress_and_only_this_runs(trained_study, tmp_path):
    """:func:`running_block` on the trained study as it was while one training ran (its log written now):
    that job with its epoch and its bar's last update; a log older than the run's start is not a job of it."""
    import time

    from eegexp.artifacts.report import read_study_config
    from eegexp.stages.status import ConsoleProgress, running_block

    root, _ = trained_study
    mid, running, bar = midway(root, tmp_path)
    cfg = read_study_config(mid)
    block = running_block(mid, cfg, since=0.0)
    lines = block.splitlines()
    assert lines[0] == "eegexp: 11 of 30 jobs done, 1 running", lines
    assert lines[1].split()[:2] == ["train", running] and lines[1].endswith(f"epoch 1 of 2; {bar}"), lines
    assert len(lines) == 2 and "\x1b" not in block
    assert running_block(mid, cfg, since=time.time() + 60) is None  # a log of before the run started
    # the thread prints the block once it sees it, and not again while it does not change
    import io

    out = io.StringIO()
    t = ConsoleProgress(mid, cfg, 0.01, out)
    t.since = 0.0  # the run "started" before the copy's logs were written
    t.start()
    give_up = time.monotonic() + 120
    while t.looks < 5:  # five looks at the study
        assert time.monotonic() < give_up, "the progress thread does not look"
        time.sleep(0.01)
    t.stop()
    t.join()
    assert out.getvalue() == block + "\n" and t.shown == 1


def test_snakemake_in_a_terminal_shows_the_captures_frames_as_they_come(tmp_path):
    """A real ``snakemake`` in a pseudo-terminal, capturing the test session: between its own lines,
    the capture's frames of the plan and its progress bar."""
    import os
    import pty

    from tests.helpers import snakemake_cmd

    master, slave = pty.openpty()
    env = {**os.environ, "EEGEXP_PROGRESS": "0.2"}
    proc = subprocess.Popen(snakemake_cmd(["--cores", "1", "--config", f"paths={{results: {tmp_path}}}",
                                           "capture={sessions: {test: {n_frames: 8}}}", "--",
                                           str(tmp_path / "tiny" / "capture" / "test" / "frames.csv")]),
                            cwd=ROOT, env=env, stdin=slave, stdout=slave, stderr=slave)
    os.close(slave)
    chunks = []
    while True:
        try:
            data = os.read(master, 65536)
        except OSError:  # the terminal's other end closed: the run is over
            break
        if not data:
            break
        chunks.append(data)
    os.close(master)
    text = b"".join(chunks).decode("utf-8", "replace")
    assert proc.wait() == 0, text[-3000:]
    text = b"".join(chunks).decode("utf-8", "replace")
    shown = [ln for ln in text.replace("\r", "\n").split("\n") if ln.strip().startswith("capture test")]
    assert any(re.search(r"capture test\s+\d of 8 frames", ln) for ln in shown), text[-3000:]
    assert "eegexp: 0 of " in text and " jobs done, 1 running" in text, text[-3000:]
