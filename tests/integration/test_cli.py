"""The stage apps from the command line: one-line errors, the eegexp console script."""

import subprocess
import sys

from tests.helpers import ROOT


def test_cli_reports_one_line_and_exit_1(tmp_path, env):
    out = tmp_path / "cap"
    r = subprocess.run(
        [sys.executable, "-m", "eegexp", "capture", f"out_dir={out}", "capture.sessions.train.n_frames=0"],
        capture_output=True, text=True, cwd=ROOT, env=env,
    )
    assert r.returncode == 1
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert lines == ["eegexp capture: error: capture.sessions.train.n_frames: 0 must be >= 1"]
    assert not (out / "frames.csv").exists()


def test_eegexp_console_script_dispatches(tmp_path, env):
    r = subprocess.run([sys.executable, "-m", "eegexp.cli", "--help"], capture_output=True, text=True, env=env)
    assert r.returncode == 0 and "capture" in r.stdout
    r = subprocess.run([sys.executable, "-m", "eegexp.cli", "teleport"], capture_output=True, text=True, env=env)
    assert r.returncode == 2 and "unknown stage" in r.stderr
    # a stage through the dispatcher finds conf/ as `python -m eegexp <stage>` does
    r = subprocess.run([sys.executable, "-m", "eegexp.cli", "capture", "session=test", "--cfg", "job", "--resolve"],
                       capture_output=True, text=True, env=env, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "out_dir: results/tiny/capture/test" in r.stdout


def test_a_mistyped_key_on_the_command_line_is_one_line(env):
    r = subprocess.run([sys.executable, "-m", "eegexp", "labels", "+labels.serch_radius_px=3"], capture_output=True,
                       text=True, env=env)
    assert r.returncode == 1
    assert r.stderr.strip() == ("eegexp labels: error: +labels.serch_radius_px: the config's sections take no new keys "
                                "(a + adds one that nothing reads); did you mean labels.search_radius_px?")
