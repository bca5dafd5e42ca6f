"""Report stage (paper Table 1, Fig. 2): built only from cached artifacts, in seconds.

``python -m eegexp report out_dir=results/tiny/report``

Reads every ``runs/*/metrics.json``, ``labels/quality.csv`` (the "Gen. Labels" rows) and
``calibration/report.csv``; writes ``table1.{md,tex,html,csv}`` (the paper's layout, rows in
``grid``'s order with the model configs' short names, the paper's own numbers beside ours),
``calibration.{md,html}``, ``latency.csv`` and the figures (:mod:`eegexp.reporting`).
"""

from __future__ import annotations

import logging
from pathlib import Path

import hydra
import numpy as np
import pandas as pd
from omegaconf import DictConfig, OmegaConf

from ..artifacts.annotations import read_manual
from ..artifacts.calibration import read_report
from ..artifacts.capture import read_camera, read_depth, truth_targets
from ..artifacts.dataset import crop_box_of, read_dataset, row_sessions
from ..artifacts.labels import read_quality
from ..artifacts.layout import Layout, ReportDir, RunDir, adapt_variant, run_name
from ..artifacts.report import LATENCY, SPLITS, read_paper_table, write_figure, write_table, write_text
from ..artifacts.runs import read_history, read_metrics, read_predictions, read_summary
from ..config.tree import conf_dir
from ..core.data import electrode_index
from ..core.errors import ArtifactError, ConfigError
from ..learn.data import dataset_window
from ..reporting import adapt as rep
from ..reporting.figures import Drawing, QualitativeFrame, best_runs, per_electrode, qualitative, training_curves
from ..reporting.splits import figure as split_figure
from ..reporting.splits import frame_errors, render_md, split_tables
from ..reporting.tables import calibration_html, calibration_md, collect, render, training_note
from . import CONF_PATH, run_app, run_stage

log = logging.getLogger("eegexp.report")


def check_grid(runs_dir: Path, grid, allow_missing: bool) -> None:
    """Every run of the configured grid must have its metrics.json: a missing one is an error
    naming it, or with ``report.allow_missing`` a warning and an empty row."""
    missing = [run_name(a, m, t) for a in grid.archs for m in grid.modalities for t in grid.targets
               if not RunDir(runs_dir / run_name(a, m, t)).metrics.exists()]
    if missing and not allow_missing:
        raise ArtifactError(
            f"{runs_dir}: no metrics.json for run(s) {missing}; evaluate them, or set report.allow_missing=true "
            "to show them as empty rows"
        )
    for name in missing:
        log.warning("run %s has no metrics.json: its row of Table 1 stays empty", name)


def report(cfg: DictConfig, progress: bool = True) -> Path:
    rc = cfg.report
    out = ReportDir(cfg.out_dir)
    runs_dir = Path(rc.runs_dir)
    metrics = {p.parent.name: read_metrics(p) for p in sorted(runs_dir.glob("*/metrics.json"))}
    if not metrics:
        raise ArtifactError(f"{runs_dir}: no */metrics.json (run the evaluate stage)")
    check_grid(runs_dir, cfg.grid, bool(rc.allow_missing))
    # read before the figures' processes are forked: pandera's first check of a table sets it up (0.2 s,
    # it imports hypothesis where that is installed), and the forked processes share that set-up
    quality = read_quality(rc.label_quality) if Path(rc.label_quality).exists() else None
    out.figures_dir.mkdir(parents=True, exist_ok=True)
    # the figures are drawn in forked processes (report.workers) while this one writes the tables
    drawing = Drawing([  # the longest first: two workers then end together
        (_qualitative, (out, runs_dir, metrics, Path(cfg.evaluate.dataset_dir), Path(cfg.evaluate.manual),
                        Path(cfg.labels.manual_capture_dir))),
        (_training_curves, (out, runs_dir, metrics)), (_per_electrode, (out, metrics))], int(rc.workers))
    try:
        rows = tables(cfg, out, runs_dir, metrics, quality)
    except BaseException:
        drawing.cancel()
        raise
    made = drawing.wait()
    log.info("report: Table 1 with %d rows, %d figures -> %s", rows, len(made), out.path)
    return out.path


def _training_curves(out: ReportDir, runs_dir: Path, metrics: dict[str, dict]) -> list[Path]:
    runs = {name: RunDir(runs_dir / name) for name in metrics}
    fig = training_curves({name: read_history(r.history) for name, r in runs.items() if r.history.exists()})
    return [write_figure(out.figure("training_curves.png"), fig)] if fig else []


def _per_electrode(out: ReportDir, metrics: dict[str, dict]) -> list[Path]:
    fig = per_electrode(metrics)
    return [write_figure(out.figure("per_electrode.png"), fig)] if fig else []


def _qualitative(out: ReportDir, runs_dir: Path, metrics: dict[str, dict], dataset_dir: Path, manual: Path,
                 capture_dir: Path) -> list[Path]:
    frame = qualitative_frame(runs_dir, best_runs(metrics), dataset_dir, manual, capture_dir)
    return [write_figure(out.figure("qualitative.png"), qualitative(frame), dpi=110)] if frame else []


def qualitative_frame(runs_dir: Path, best: dict[str, str], dataset_dir: Path, manual_path: Path,
                      capture_dir: Path) -> QualitativeFrame | None:
    """The qualitative figure's frame: the test dataset's first frame of the manual labels' session,
    its generated, manual and predicted (by the ``best`` runs) electrodes, its crop's point cloud."""
    if not best:
        return None
    ds = read_dataset(dataset_dir)
    meta = ds["meta"]
    el = electrode_index(meta["electrodes"])  # the paper's figure: the electrodes (not the fiducials learned too)
    names = [meta["electrodes"][i] for i in el]
    box = crop_box_of(meta)
    session = capture_dir.name  # a test split of several sessions: a frame of the manual labels' one
    k = next((i for i, s in enumerate(row_sessions(meta)) if s == session), 0)
    fr = meta["frames"][k]
    manual = read_manual(manual_path) if manual_path.exists() else pd.DataFrame()
    man = manual[manual["frame"] == fr].set_index("electrode") if len(manual) else pd.DataFrame()

    def predicted(target: str, cols: list[str]) -> np.ndarray:
        pred = read_predictions(RunDir(runs_dir / best[target]).predictions, cols)
        pred = pred[(pred["frame"] == fr) & ((pred["session"] == session) if "session" in pred else True)]
        return pred.set_index("electrode").loc[names, cols].to_numpy()

    none = np.zeros((0, 2))
    frame = dict(frame=int(fr), runs=best, rgb=None, scale=float(meta["scale"]), generated_2d=none, predicted_2d=none,
                 manual_2d=none, cloud=None, generated_3d=none, predicted_3d=none, manual_3d=none)
    if "2d" in best:
        frame.update(rgb=np.asarray(ds["rgb"][k]), generated_2d=np.asarray(ds["targets_2d"][k])[el],
                     predicted_2d=predicted("2d", ["u", "v"]) - box[:2],
                     manual_2d=man[["u", "v"]].to_numpy() - box[:2] if len(man) else none)
    if "3d" in best:
        camera = read_camera(capture_dir)
        cloud = camera.depth.backproject(read_depth(capture_dir, int(fr), camera))
        cloud = cloud[box[1] : box[1] + box[3], box[0] : box[0] + box[2]].reshape(-1, 3)
        frame.update(cloud=cloud[np.isfinite(cloud).all(1)], generated_3d=np.asarray(ds["targets_3d"][k])[el],
                     predicted_3d=predicted("3d", ["x", "y", "z"]),
                     manual_3d=man[["x", "y", "z"]].to_numpy() if len(man) else np.zeros((0, 3)))
    return QualitativeFrame(**frame)


def group_option(group: str, name: str) -> DictConfig:
    """One option of a config group as written in conf/ (e.g. ``model/densenet121.yaml``)."""
    path = conf_dir() / group / f"{name}.yaml"
    if not path.is_file():
        raise ConfigError(f"{group}: no option {name!r} ({path} does not exist)")
    return OmegaConf.load(path)


def tables(cfg: DictConfig, out: ReportDir, runs_dir: Path, metrics: dict[str, dict], quality: pd.DataFrame | None) -> int:
    """Table 1 (md, tex, html, csv), the calibration table, the latencies and the test splits' blocks
    (``quality``: the label quality table, if there is one); returns Table 1's number of rows."""
    rc = cfg.report
    shorts = {a: group_option("model", a).short for a in cfg.grid.archs}
    table = collect(metrics, quality, cfg.grid, shorts)
    summaries = {name: read_summary(RunDir(runs_dir / name).summary) for name in metrics}
    meta = read_dataset(cfg.evaluate.dataset_dir)["meta"]  # the test set: the training crop and scale
    note = training_note(summaries, meta["scale"], meta["input_size"])
    paper = read_paper_table()
    merged = table.merge(paper.drop(columns=["arch", "modality"]), on=["target", "row"], how="left",
                         suffixes=("", "_paper"))
    paper_cols = {c: f"paper_{c}" for c in paper.columns if c.startswith(("gen_", "man_"))}
    merged = merged.rename(columns={f"{c}_paper": v for c, v in paper_cols.items()})
    write_table(out.file("table1.csv"), merged)
    for fmt in ("md", "tex", "html"):
        write_text(out.file(f"table1.{fmt}"), render(table, paper, fmt, note))
    if Path(rc.calibration).exists():
        rep = read_report(rc.calibration)
        write_text(out.file("calibration.md"), calibration_md(rep))
        write_text(out.file("calibration.html"), calibration_html(rep))
    lat = [{"run": name, **r} for name, m in metrics.items() for r in m.get("runtimes", [])]
    write_table(out.file("latency.csv"), pd.DataFrame(lat, columns=[c.name for c in LATENCY.columns]))
    test_splits = [s for s in cfg.dataset.splits if s != "train"]
    if len(test_splits) > 1:  # seen and unseen phantoms: a block per split
        split_report(cfg, runs_dir, out, test_splits, note)
    if cfg.adapt.sessions:
        adapt_report(cfg, runs_dir, out, test_splits)
    return len(table)


def run_errors(run: RunDir, split: str, ds: dict, against: dict | None = None) -> tuple[dict, np.ndarray, np.ndarray]:
    """A run's metrics on ``split`` (dataset ``ds``), its per-frame errors and each frame's session; the errors
    against the generated labels, or with ``against`` (target -> (rows, N, k)) against that."""
    m = read_metrics(run.metrics_of(split))
    cols = ["u", "v"] if m["target"] == "2d" else ["x", "y", "z"]
    ref = None if against is None else against[m["target"]]
    return (m, *frame_errors(read_predictions(run.predictions_of(split), cols), ds, m["target"], ref))


def adapt_report(cfg: DictConfig, runs_dir: Path, out: ReportDir, test_splits: list[str]) -> None:
    """``adapt.md``, ``adapt.csv`` and ``figures/adapt.png``: each test split's cost to the adapted runs of the
    grid unchanged, and each adaptation's error against its k (adapt.sessions, adapt.runs); against the
    generated labels, and on the simulator against the truth as well."""
    L = Layout(runs_dir.parent)
    datasets = {s: read_dataset(L.dataset(s).path) for s in test_splits}
    truths = {s: split_truth(L.captures, datasets[s]) for s in test_splits}
    references = {"generated": None, **({"truth": truths} if all(t is not None for t in truths.values()) else {})}
    shift_rows, curve_rows = [], []
    for against, truth in references.items():
        def errors(run, split, truth=truth):
            return run_errors(run, split, datasets[split], None if truth is None else truth[split])[:2]

        shifts = {s: {r: errors(L.run(r), s) for r in cfg.adapt.runs if L.run(r).metrics_of(s).exists()}
                  for s in test_splits}
        shift_rows.append(rep.shift_table(shifts, int(cfg.seed)).assign(against=against))
        curve_rows.append(rep.curve_table(adapt_curves(cfg, L, errors), int(cfg.seed)).assign(against=against))
    shift_rows, curve_rows = pd.concat(shift_rows, ignore_index=True), pd.concat(curve_rows, ignore_index=True)
    write_table(out.adapt_csv, curve_rows)
    write_text(out.adapt_md, rep.render_md(shift_rows, curve_rows))
    if len(curve_rows):
        write_figure(out.adapt_figure, rep.figure(curve_rows))


def adapt_curves(cfg: DictConfig, L: Layout, errors) -> dict:
    """(session, run) -> variant -> (metrics, per-frame errors, its adapt record) of each adaptation of the DAG
    that has its evaluation, the grid's run itself as the source; ``errors(run, split)`` gives the first two."""
    modes = list(cfg.adapt.modes)
    variants = [adapt_variant(m, k) for m in modes if m != "reference" for k in cfg.adapt.ks]
    variants += [adapt_variant("reference", None)] if "reference" in modes else []
    curves = {}
    for session, split in cfg.adapt.sessions.items():
        for r in cfg.adapt.runs:
            vs = {}
            if L.run(r).metrics_of(split).exists():
                vs[rep.SOURCE] = (*errors(L.run(r), split), {"mode": rep.SOURCE, "k": 0})
            for v in variants:
                d = L.adapt_run(session, r, v)
                if d.metrics_of(split).exists():
                    summary = read_summary(d.summary)
                    vs[v] = (*errors(d, split), {**summary["adapt"],
                                                 "frames_trained": summary["train_frames"] + summary["val_frames"]})
            if vs:
                curves[(session, r)] = vs
    return curves


def split_truth(captures: Path, ds: dict) -> dict[str, np.ndarray] | None:
    """The simulator's truth of a dataset's rows, per target in the network's units as its targets are
    (None: a session without truth)."""
    meta = ds["meta"]
    t = truth_targets(captures, row_sessions(meta), meta["frames"], meta["electrodes"], ["u", "v", "x", "y", "z"])
    return None if t is None else {"2d": dataset_window(meta).to_crop(t[..., :2]), "3d": t[..., 2:]}


def split_report(cfg: DictConfig, runs_dir: Path, out: ReportDir, test_splits: list[str], note: str | None) -> None:
    """``splits.md`` and ``splits.csv``: each test split's block, the verdict and per-electrode errors."""
    datasets = Path(cfg.evaluate.dataset_dir).parent  # dataset/{split}/
    names = [run_name(a, m, t) for a in cfg.grid.archs for m in cfg.grid.modalities for t in cfg.grid.targets]
    blocks, per_electrode = {}, {}
    for split in test_splits:
        ds = read_dataset(datasets / split)
        runs = {}
        for name in names:
            run = RunDir(runs_dir / name)
            if not run.metrics_of(split).exists():
                continue  # report.allow_missing: check_grid has named it for the test split
            runs[name] = run_errors(run, split, ds)
        blocks[split] = {"unseen": bool(cfg.dataset.splits[split].unseen), "runs": runs}
        per_electrode[split] = {n: r[0]["generated"]["per_electrode"] for n, r in runs.items()}
    table, comparisons = split_tables(blocks, int(cfg.seed))
    write_table(out.splits_csv, table[[c.name for c in SPLITS.columns]])
    write_text(out.splits_md, render_md(table, comparisons, per_electrode, note))
    write_figure(out.splits_figure, split_figure(table))


@hydra.main(version_base="1.3", config_path=CONF_PATH, config_name="config")
def app(cfg: DictConfig) -> None:
    run_stage("report", report, cfg)


def main() -> None:
    run_app("report", app)


if __name__ == "__main__":
    main()
