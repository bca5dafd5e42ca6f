"""``eegexp compare``: two studies side by side, the config values that differ and each run's metrics with
the difference, printed and written as markdown and HTML."""

import json
import shutil
import subprocess

import pytest
import yaml

from tests.helpers import PYTHON, ROOT, STUDY_RUNS

# it copies the shared study's report/.hydra: on the worker of the e2e test that deletes and rebuilds the
# report, never while it does
pytestmark = pytest.mark.xdist_group("checkout")


def _second_study(root, tmp_path):
    """A copy of the study's report config and runs' results, as a study trained one epoch more would be:
    its config says so and one run's error is 1 higher."""
    other = tmp_path / "other"
    shutil.copytree(root / "report" / ".hydra", other / "report" / ".hydra")
    for run in (root / "runs").iterdir():
        for f in ("metrics.json", "train.json"):
            if (run / f).exists():
                (other / "runs" / run.name).mkdir(parents=True, exist_ok=True)
                shutil.copy(run / f, other / "runs" / run.name / f)
    cfg_path = next((other / "report" / ".hydra").glob("*/config.yaml"))
    cfg = yaml.safe_load(cfg_path.read_text().replace(str(root), str(other)))  # its paths: its own folder
    epochs = cfg["train"]["epochs"]
    cfg["train"]["epochs"] = epochs + 1
    cfg_path.write_text(yaml.safe_dump(cfg))
    m_path = other / "runs" / "densenet121-rgbd-3d" / "metrics.json"
    m = json.loads(m_path.read_text())
    mae = m["generated"]["mae"]
    m["generated"]["mae"] = mae + 1.0
    m_path.write_text(json.dumps(m))
    return other, epochs, mae


def test_compare_shows_what_differs_between_two_studies(trained_study, tmp_path):
    root, _ = trained_study
    other, epochs, mae = _second_study(root, tmp_path)
    out = tmp_path / "cmp"
    r = subprocess.run([PYTHON, "-m", "eegexp", "compare", str(root), str(other), "--out", str(out)], cwd=ROOT,
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    md = (out / "compare.md").read_text()
    assert md in r.stdout and (out / "compare.html").read_text().startswith("<!doctype html>")
    assert f"1 config value(s) differ, {STUDY_RUNS} run(s) compared" in r.stdout
    section = md.split("## Config values that differ")[1].split("## Metrics")[0]
    rows = [ln for ln in section.splitlines() if ln.startswith("| ") and not ln.startswith("| key")]
    # the one value that differs; the studies' own folders (paths, out_dir) are not a difference
    assert rows == [f"| train.epochs | {epochs} | {epochs + 1} |"], rows
    line = next(ln for ln in md.splitlines() if ln.startswith("| densenet121-rgbd-3d | gen_mae |"))
    cells = [c.strip() for c in line.strip("|").split("|")]
    assert cells[2] == "mm" and float(cells[3]) == float(f"{mae:.4g}") and cells[5] == "+1"  # worse: not bold
    unchanged = next(ln for ln in md.splitlines() if ln.startswith("| densenet121-rgbd-2d | gen_mae |"))
    assert unchanged.rstrip().endswith("| +0 |")


def test_compare_refuses_a_folder_that_is_not_a_study(trained_study, tmp_path):
    root, _ = trained_study
    r = subprocess.run([PYTHON, "-m", "eegexp", "compare", str(root), str(tmp_path)], cwd=ROOT, capture_output=True,
                       text=True)
    assert r.returncode == 1
    assert r.stderr.strip() == (f"eegexp compare: error: {tmp_path}: no composed config (report/.hydra/*/config.yaml, "
                                "nor a training's or a capture's): no job of a study has run here")
