"""Table 1 from metrics (eegexp/reporting/tables.py) and the report stage's grid check."""

import json
import os

import numpy as np
import pandas as pd
from omegaconf import OmegaConf

from eegexp.artifacts.report import read_paper_table as paper_table
from eegexp.artifacts.runs import read_metrics
from eegexp.reporting.tables import collect, render

SHORTS = {"densenet121": "DN", "seresnext50": "SR"}  # conf/model/*.yaml's short names
PAPER_GRID = OmegaConf.create({"archs": ["densenet121", "seresnext50"], "modalities": ["rgb", "rgbd", "d"],
                               "targets": ["2d", "3d"]})


def _collect(folder, quality, grid):
    """Table 1 as the report stage builds it from a folder of runs."""
    metrics = {p.parent.name: read_metrics(p) for p in sorted(folder.glob("*/metrics.json"))}
    return collect(metrics, quality, grid, SHORTS)


def _metrics(mae):
    return {"mae": mae, "mae_std": mae / 2, "rmae": mae / 40, "rmae_std": 0.002, "acc": 0.99, "per_electrode": {}}


def test_paper_table_is_shipped():
    p = paper_table()
    assert len(p) == 14 and set(p["target"]) == {"2d", "3d"}
    assert p.set_index(["target", "row"]).loc[("3d", "SR RGBD"), "man_mae"] == 5.69


def test_table1_from_metrics(tmp_path):
    rng = np.random.default_rng(0)
    maes = {}
    for arch in ("densenet121", "seresnext50"):
        for mod in ("rgb", "d", "rgbd"):
            for target in ("2d", "3d"):
                run = tmp_path / f"{arch}-{mod}-{target}"
                run.mkdir()
                mae = float(rng.uniform(1, 9))
                maes[(target, arch, mod)] = mae
                (run / "metrics.json").write_text(json.dumps({
                    "run": run.name, "arch": arch, "modality": mod, "target": target, "generated": _metrics(mae),
                    "manual": _metrics(mae + 1), "latency_ms": {"cpu": 80.0}}))
    quality = pd.DataFrame([{"target": t, "reference": "manual", "mae": 1.2, "mae_std": 0.9, "rmae": 0.03,
                             "rmae_std": 0.005, "acc": 0.999} for t in ("2d", "3d")])
    table = _collect(tmp_path, quality, PAPER_GRID)
    assert table["row"].tolist()[:7] == ["Gen. Labels", "DN RGB", "DN RGBD", "DN D", "SR RGB", "SR RGBD", "SR D"]
    assert len(table) == 14
    md = render(table, paper_table(), "md")
    lines = [ln for ln in md.splitlines() if ln.startswith("| ")]
    assert len(lines) == 1 + 14
    best2d = min((v, k) for k, v in maes.items() if k[0] == "2d")[1]
    row = {"densenet121": "DN", "seresnext50": "SR"}[best2d[1]] + " " + best2d[2].upper()
    line = next(ln for ln in lines if f"| {row} |" in ln and "2D" in md.split(ln)[0].split("3D (mm)")[0])
    assert line.count("**") == 4  # generated and manual MAE of the best row, in bold
    # the paper's number in parentheses beside ours
    dn_rgb = next(ln for ln in lines if "| DN RGB |" in ln)
    assert "(0.71 ± 0.59)" in dn_rgb and "(1.30 ± 1.50)" in dn_rgb
    tex = render(table, paper_table(), "tex")
    assert "\\multirow{7}{*}{2D (px)}" in tex and "\\bm{" in tex and tex.strip().endswith("\\end{tabular}")


def test_a_missing_run_is_named_or_an_empty_row(tmp_path, caplog):
    import pytest

    from eegexp.core.errors import ArtifactError
    from eegexp.stages.report import check_grid

    grid = OmegaConf.create({"archs": ["densenet121"], "modalities": ["rgb", "d"], "targets": ["2d"]})
    run = tmp_path / "densenet121-rgb-2d"
    run.mkdir()
    (run / "metrics.json").write_text(json.dumps({"run": run.name, "arch": "densenet121", "modality": "rgb", "target": "2d",
                                                  "generated": _metrics(1.0), "manual": _metrics(2.0)}))
    with pytest.raises(ArtifactError, match=r"\['densenet121-d-2d'\]"):
        check_grid(tmp_path, grid, allow_missing=False)
    check_grid(tmp_path, grid, allow_missing=True)
    assert "densenet121-d-2d has no metrics.json" in caplog.text
    table = _collect(tmp_path, None, grid)
    assert table["row"].tolist() == ["DN RGB", "DN D"] and np.isnan(table.loc[1, "gen_mae"])
    assert "| DN D | - (1.50 ± 1.30)" in render(table, paper_table(), "md")


def test_html_table_and_negative_correlations(tmp_path):
    """The HTML page (for Snakemake's report) has the same rows and bold cells; a negative aCC
    (an untrained model) is printed, not mistaken for a missing value."""
    for arch, mod, target, mae, acc in (("densenet121", "rgb", "2d", 3.0, -0.25), ("densenet121", "d", "2d", 2.0, 0.5)):
        run = tmp_path / f"{arch}-{mod}-{target}"
        run.mkdir()
        m = {**_metrics(mae), "acc": acc}
        (run / "metrics.json").write_text(json.dumps({"run": run.name, "arch": arch, "modality": mod, "target": target,
                                                      "generated": m, "manual": m}))
    grid = OmegaConf.create({"archs": ["densenet121"], "modalities": ["rgb", "d"], "targets": ["2d"]})
    table = _collect(tmp_path, None, grid)
    md = render(table, paper_table(), "md")
    assert "| DN RGB | 3.00 ± 1.50 (0.71 ± 0.59) | 75 ± 2 (25 ± 2) | -0.250 (0.999) |" in md
    html = render(table, paper_table(), "html")
    assert html.count("<tr") == 2 + 2 and html.count("<b>2.00 ± 1.00</b>") == 2
    assert "-0.250 <span class=\"paper\">(0.999)</span>" in html
    import pytest

    with pytest.raises(ValueError, match="unknown format 'rst'"):
        render(table, paper_table(), "rst")


def test_the_note_above_table1_says_how_the_models_were_trained(tmp_path):
    """A grid of a few epochs is called a pipeline check in every format; a smaller grid says how it
    differs from the paper; the paper's setting says so. The facts come from each run's train.json."""
    from eegexp.artifacts.runs import read_summary, write_summary
    from eegexp.reporting.tables import training_note

    def summaries(epochs, frames, pretrained):
        out = {}
        for run in ("densenet121-rgb-2d", "densenet121-d-2d"):
            p = tmp_path / f"{run}-{epochs}.json"
            write_summary(p, {"run": run, "device": "cpu", "epochs": epochs, "best_epoch": 1, "best_val_loss": 0.5,
                              "mean_predictor_val_loss": 1.0, "train_frames": frames - 3, "val_frames": 3,
                              "seconds": 1.0, "unit": "px", "precision": "bf16", "pretrained": pretrained})
            out[run] = read_summary(p)
        return out

    tiny = training_note(summaries(2, 24, False), 0.5, [127, 135])
    assert tiny.startswith("A pipeline check, not accuracy: the models were trained 2 epochs on 24 frames at 0.5x "
                           "the crop's resolution (135x127 px inputs) from random weights.")
    assert "not how well the method works" in tiny and "experiment=paper on a GPU" in tiny
    small = training_note(summaries(12, 200, False), 0.5, [127, 135])
    assert small.startswith("Smaller than the paper's setting: the models were trained 12 epochs on 200 frames")
    assert training_note(summaries(300, 3000, True), 1.0, [254, 270]).startswith("Trained as in the paper")
    assert training_note({}, 1.0, [254, 270]) is None
    grid = OmegaConf.create({"archs": ["densenet121"], "modalities": ["rgb"], "targets": ["2d"]})
    run = tmp_path / "runs" / "densenet121-rgb-2d"
    run.mkdir(parents=True)
    (run / "metrics.json").write_text(json.dumps({"run": run.name, "arch": "densenet121", "modality": "rgb", "target": "2d",
                                                  "generated": _metrics(40.0), "manual": _metrics(41.0)}))
    table = _collect(run.parent, None, grid)
    md, tex, html = (render(table, paper_table(), f, tiny) for f in ("md", "tex", "html"))
    assert md.splitlines()[0] == f"**{tiny}**"
    assert "\\emph{A pipeline check, not accuracy:" in tex and tex.strip().endswith("\\end{tabular}")
    assert "<p class='note'>A pipeline check, not accuracy:" in html
    assert "pipeline check" not in render(table, paper_table(), "md")  # no note, none shown
    import pytest

    from eegexp.core.errors import ArtifactError

    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({**summaries(2, 24, False)["densenet121-rgb-2d"], "epochs": "2"}))
    with pytest.raises(ArtifactError, match=r"bad.json: key epochs"):
        read_summary(bad)


DRAWING_SCRIPT = r"""
import os, sys, threading
from pathlib import Path
from eegexp.core.errors import ArtifactError
from eegexp.reporting.figures import Drawing

def pid_figure(path):  # a figure function: writes the id of the process that ran it
    Path(path).write_text(str(os.getpid()))
    return [Path(path)]

def broken_figure(path):
    raise ArtifactError(f"{path}: cannot draw")

out = Path(sys.argv[1])
tasks = [(pid_figure, (out / name,)) for name in ("a", "b", "c")]
paths = Drawing(tasks, workers=int(sys.argv[2])).wait()
print("order", [p.name for p in paths])
print("pids", os.getpid(), sorted({int(p.read_text()) for p in paths}))
try:
    Drawing([tasks[0], (broken_figure, (out / "x",))], workers=int(sys.argv[2])).wait()
except ArtifactError as e:
    print("error", e)
"""


def _drawing(tmp_path, workers):
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-c", DRAWING_SCRIPT, str(tmp_path), str(workers)], capture_output=True,
                       text=True)
    assert r.returncode == 0, r.stderr
    lines = dict(ln.split(" ", 1) for ln in r.stdout.splitlines())
    own, pids = lines["pids"].split(" ", 1)
    return lines, int(own), json.loads(pids)


def test_figures_are_drawn_by_forked_workers_in_order_and_their_errors_raised(tmp_path):
    """The report's figures (reporting.figures.Drawing) in two forked processes: every figure drawn, the
    paths in the tasks' order, none in the calling process, and a figure's error raised by wait(); with
    one worker, all in the calling process."""
    lines, own, pids = _drawing(tmp_path, 2)
    assert lines["order"] == "['a', 'b', 'c']"
    assert own not in pids and 1 <= len(pids) <= 2, (own, pids)
    assert lines["error"] == f"{tmp_path / 'x'}: cannot draw"
    lines, own, pids = _drawing(tmp_path, 1)
    assert lines["order"] == "['a', 'b', 'c']" and pids == [own]
    assert lines["error"] == f"{tmp_path / 'x'}: cannot draw"


def _pid_figure(path):
    path.write_text(str(os.getpid()))
    return [path]


def test_figures_are_drawn_in_this_process_while_another_thread_runs(tmp_path):
    """A fork copies only the calling thread (a lock another thread holds stays locked in the child):
    with a second thread alive, Drawing draws in the calling process."""
    import threading

    from eegexp.reporting.figures import Drawing

    stop = threading.Event()
    t = threading.Thread(target=stop.wait)
    t.start()
    try:
        paths = Drawing([(_pid_figure, (tmp_path / "a",)), (_pid_figure, (tmp_path / "b",))], workers=2).wait()
    finally:
        stop.set()
        t.join()
    assert [int(p.read_text()) for p in paths] == [os.getpid()] * 2
