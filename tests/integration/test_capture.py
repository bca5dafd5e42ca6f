"""The capture stage: the artifact contract, determinism, resume, refusal of bad plans."""

import json
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from eegexp.artifacts.capture import FRAME_COLUMNS, read_camera
from eegexp.capture.acquisition import read_journal
from eegexp.config.composition import compose
from eegexp.core import geometry as geo
from eegexp.core.errors import ArtifactError
from eegexp.core.io import read_png
from eegexp.stages.capture import capture, planned_poses
from tests.helpers import ROOT, small_capture_overrides


def artifact_files(folder: Path) -> dict[str, bytes]:
    """Every artifact of a capture folder (not Hydra's own logs), by relative path."""
    return {
        str(p.relative_to(folder)): p.read_bytes()
        for p in sorted(folder.rglob("*"))
        if p.is_file() and ".hydra" not in p.parts
    }


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """One uninterrupted 4-frame test-session capture."""
    out = tmp_path_factory.mktemp("ref") / "test"
    capture(compose(small_capture_overrides(out, n=4)), progress=False)
    return out


def test_artifacts_follow_the_contract(reference):
    frames = pd.read_csv(reference / "frames.csv")
    assert list(frames.columns) == FRAME_COLUMNS
    assert frames["frame"].tolist() == [0, 1, 2, 3]
    assert np.all(np.diff(frames["t_pose"]) > 0)
    for i in frames["frame"]:
        color = read_png(reference / "frames" / f"{i:06d}_color.png", color=True)
        depth = read_png(reference / "frames" / f"{i:06d}_depth.png", color=False)
        assert color.shape == (1080, 1920, 3) and color.dtype == np.uint8
        assert depth.shape == (424, 512) and depth.dtype == np.uint16
    cam = read_camera(reference / "camera.json")
    assert cam.depth.width == 512 and cam.color.width == 1920
    rig = json.loads((reference / "rig.json").read_text())
    assert rig["backend"] == "sim" and rig["n_frames"] == 4 and "open3d" in rig["versions"]
    # the logged pose is the one the robot reports (mm, rotation vector), close to the plan
    cfg = compose(small_capture_overrides(reference, n=4))
    plan = planned_poses(cfg, "test")
    logged = geo.pose_to_T(frames[["x", "y", "z", "rx", "ry", "rz"]].to_numpy())
    assert np.all(geo.pose_distance(logged, plan)[0] < 0.1)
    # simulator truth: 8 electrodes per frame, in K and in pixels
    el = pd.read_csv(reference / "truth" / "electrodes.csv")
    assert len(el) == 4 * 8 and set(el.columns) >= {"frame", "electrode", "x", "y", "z", "u", "v", "visible"}
    assert el["visible"].sum() > 12
    static = json.loads((reference / "truth" / "static.json").read_text())
    geo.check_transform(np.array(static["T_R_K"]), "T_R_K")


def test_same_config_gives_byte_identical_artifacts(reference, tmp_path):
    again = tmp_path / "test"
    capture(compose(small_capture_overrides(again, n=4)), progress=False)
    assert artifact_files(again) == artifact_files(reference)


def test_rerun_of_a_finished_capture_recaptures_nothing(tmp_path):
    out = tmp_path / "test"
    cfg = compose(small_capture_overrides(out, n=2))
    capture(cfg, progress=False)
    png = out / "frames" / "000000_color.png"
    stamp = png.stat().st_mtime_ns
    # as Snakemake does before it reruns the job: its declared outputs removed, the images' folder too
    (out / "frames.csv").unlink()
    shutil.rmtree(out / "frames")
    shutil.rmtree(out / "truth")
    capture(cfg, progress=False)
    assert png.stat().st_mtime_ns == stamp  # the same file, linked back from .kept/, not captured again
    assert (out / "frames.csv").exists() and (out / "truth" / "static.json").exists()


def test_killed_capture_resumes_without_loss_duplication_or_reordering(reference, tmp_path, env):
    out = tmp_path / "test"
    args = [sys.executable, "-m", "eegexp", "capture", *small_capture_overrides(out, n=4)]
    proc = subprocess.Popen(args, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    journal = out / "journal.jsonl"
    deadline = time.time() + 120
    while time.time() < deadline:
        if journal.exists() and len(journal.read_text().splitlines()) >= 3:  # header + 2 frames
            break
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done = len(read_journal(out, json.loads(journal.read_text().splitlines()[0])["plan"]))
    assert 2 <= done < 4, "the capture was not interrupted mid-way"
    assert not (out / "frames.csv").exists()
    shutil.rmtree(out / "frames")  # Snakemake removes a killed job's declared outputs before its rerun
    r = subprocess.run(args, cwd=ROOT, env=env, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert f"resuming {out} at frame {done}" in r.stderr
    assert artifact_files(out) == artifact_files(reference)


def test_ctrl_c_stops_the_robot_and_keeps_what_was_captured(tmp_path, monkeypatch):
    import eegexp.stages.capture as cap_mod

    out = tmp_path / "test"
    cfg = compose(small_capture_overrides(out, n=3))
    real_make_rig = cap_mod.make_rig
    stopped = []

    def make_rig(cfg, session):
        rig = real_make_rig(cfg, session)
        grab = rig.camera.grab
        calls = {"n": 0}

        def interrupting_grab():
            calls["n"] += 1
            if calls["n"] == 2:
                raise KeyboardInterrupt
            return grab()

        rig.camera.grab = interrupting_grab
        # how many frames were saved when the robot was told to stop
        rig.robot.stop = lambda: stopped.append(len((out / "journal.jsonl").read_text().splitlines()) - 1)
        return rig

    monkeypatch.setattr(cap_mod, "make_rig", make_rig)
    with pytest.raises(KeyboardInterrupt):
        capture(cfg, progress=False)
    assert stopped[0] == 0  # the robot stopped first, then frame 0 (being written) was saved
    assert len((out / "journal.jsonl").read_text().splitlines()) - 1 == 1
    assert (out / "frames" / "000000_depth.png").exists() and not (out / "frames.csv").exists()
    monkeypatch.setattr(cap_mod, "make_rig", real_make_rig)
    capture(cfg, progress=False)
    assert pd.read_csv(out / "frames.csv")["frame"].tolist() == [0, 1, 2]


def test_plan_leaving_the_workspace_is_refused_before_any_move(tmp_path, env):
    out = tmp_path / "test"
    r = subprocess.run(
        [sys.executable, "-m", "eegexp", "capture", *small_capture_overrides(out, n=20),
         "capture.workspace.size=[900,500,300]"],
        cwd=ROOT, env=env, capture_output=True, text=True,
    )
    assert r.returncode == 1
    msg = r.stderr.strip().splitlines()[-1]
    assert msg.startswith("eegexp capture: error: capture.sessions.test plan: pose ")
    assert "leaves rig.limits.workspace along x" in msg
    assert not (out / "frames").exists()


def test_journal_of_another_plan_is_never_overwritten_on_hardware(reference):
    with pytest.raises(ArtifactError, match="different plan"):
        read_journal(reference, "0123456789abcdef", reproducible=False)
    assert read_journal(reference, "0123456789abcdef", reproducible=True) == []
