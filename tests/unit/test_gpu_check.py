"""bench/gpu_check.sh in its dry mode: every step of the GPU check but CUDA, on the CPU, tiny (a
small timm network in place of the grid's two, whose tracing by torch.compile alone takes 20 s each)."""

import csv
import os
import subprocess
import sys

from tests.helpers import ROOT


def test_gpu_check_runs_dry_and_writes_its_table(tmp_path):
    out = tmp_path / "gpu.csv"
    env = {**os.environ, "PYTHON": sys.executable}
    r = subprocess.run(["bash", "bench/gpu_check.sh", "--dry", "--models", "resnet10t", "--out", str(out)], cwd=ROOT,
                       env=env, capture_output=True, text=True)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    rows = list(csv.DictReader(out.open()))
    measures = [(x["arch"], x["measure"], x["compile"], x["processes"]) for x in rows]
    assert measures == [("resnet10t", "train", "False", "1"), ("resnet10t", "train", "True", "1"),
                        ("resnet10t", "latency_ms_batch1_bf16", "False", "1"), ("resnet10t", "shared", "False", "2"),
                        ("grid", "paper_grid_projected_h", "", "1")]
    train = [x for x in rows if x["measure"] == "train"]
    for x in train:  # seconds per epoch at the paper's 3000 frames, from the measured rate
        assert abs(float(x["epoch_s_3000_frames"]) - 3000 / float(x["images_per_s"])) < 0.1 * float(x["epoch_s_3000_frames"])
    best = max(float(x["images_per_s"]) for x in train)
    grid = rows[-1]
    assert abs(float(grid["paper_grid_h"]) - 6 * 300 * 3000 / best / 3600) < 0.1 + 0.01 * float(grid["paper_grid_h"])
    shared = rows[3]
    assert float(shared["total_images_per_s"]) >= float(shared["images_per_s"]) and int(grid["runs_per_gpu"]) >= 1
    assert float(rows[2]["latency_ms"]) > 0 and rows[0]["device"] == "cpu (dry run)"
    # without --dry on a machine with no GPU: one line, a non-zero exit
    r = subprocess.run(["bash", "bench/gpu_check.sh", str(tmp_path), "--out", str(tmp_path / "x.csv")], cwd=ROOT,
                       env=env, capture_output=True, text=True)
    assert r.returncode != 0 and "no CUDA device here" in r.stderr and not (tmp_path / "x.csv").exists()
