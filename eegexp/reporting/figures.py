"""The report's figures (matplotlib, no display): the grid's training curves, per-electrode errors,
and a qualitative test frame like the paper's Fig. 2."""

from __future__ import annotations

import threading
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_all_start_methods, get_context
from pathlib import Path

import matplotlib
import matplotlib.ticker
import numpy as np
import pandas as pd
from matplotlib.figure import Figure  # no pyplot: no display, no global figure state, 0.3 s less import

from ..artifacts.annotations import read_manual
from ..artifacts.capture import read_camera, read_depth
from ..artifacts.dataset import crop_box_of, read_dataset, row_sessions
from ..artifacts.layout import ReportDir, RunDir
from ..artifacts.runs import read_history, read_predictions
from ..core.data import electrode_index


def _reference(runs: dict) -> str:
    """The labels the figures compare against: the manual ones where any run has them."""
    return "manual" if any(m.get("manual") for m in runs.values()) else "generated"


def figures(runs_dir: Path, out: ReportDir, metrics: dict[str, dict], dataset_dir: Path, manual: Path,
            test_capture_dir: Path, workers: int = 1) -> Drawing:
    """Training curves, per-electrode errors and the qualitative frame (paper Fig. 2), drawn by
    ``workers`` processes while the caller goes on (it writes its tables): ``.wait()`` gives their paths."""
    return Drawing([  # the longest first: two workers then end together
        (qualitative, (runs_dir, out, metrics, dataset_dir, manual, test_capture_dir)),
        (training_curves, (runs_dir, out, metrics)), (per_electrode, (out, metrics))], workers)


class Drawing:
    """Figure functions (each returns the paths it wrote) run in ``workers`` processes forked from
    this one, whose imports (matplotlib, pandas: most of a report job's start) they share. A fork is
    taken only while this process runs one thread; else, and with one worker, the functions run in
    this process when :meth:`wait` is called."""

    def __init__(self, tasks: list[tuple[Callable[..., list[Path]], tuple]], workers: int = 1):
        self._tasks = tasks
        self._pool = None
        if workers > 1 and threading.active_count() == 1 and "fork" in get_all_start_methods():
            self._pool = ProcessPoolExecutor(min(workers, len(tasks)), mp_context=get_context("fork"))
            try:
                self._pending = [self._pool.submit(fn, *args) for fn, args in tasks]
            except BaseException:
                self.cancel()
                raise

    def wait(self) -> list[Path]:
        """The paths of the figures, once all are drawn; a figure's error is raised here."""
        if self._pool is None:
            return [p for fn, args in self._tasks for p in fn(*args)]
        try:
            return [p for f in self._pending for p in f.result()]
        finally:
            self.cancel()

    def cancel(self) -> None:
        """Drop the figures not yet started and wait for the workers (the caller failed)."""
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=True)
            self._pool = None
            self._tasks = []


def training_curves(runs_dir: Path, out: ReportDir, metrics: dict[str, dict]) -> list[Path]:
    """Each run's training and validation loss per epoch, a panel a run."""
    hist = {name: RunDir(runs_dir / name) for name in metrics if RunDir(runs_dir / name).history.exists()}
    if not hist:
        return []
    n = len(hist)
    cols = min(6, n)
    rows_ = int(np.ceil(n / cols))
    fig = Figure(figsize=(2.6 * cols, 2.2 * rows_))
    axes = fig.subplots(rows_, cols, squeeze=False, sharey=False)
    for ax, (name, run) in zip(axes.ravel(), hist.items()):
        h = read_history(run.history)
        ax.plot(h["epoch"], h["train_loss"], "-", label="train")
        ax.plot(h["epoch"], h["val_loss"], "-", label="val")
        ax.set_yscale("log")
        # no minor ticks: unlabelled, they were half of this figure's drawing time
        ax.yaxis.set_minor_locator(matplotlib.ticker.NullLocator())
        ax.xaxis.set_major_locator(matplotlib.ticker.MaxNLocator(integer=True))
        ax.set_title(name, fontsize=8)
        ax.tick_params(labelsize=7)
    for ax in axes.ravel()[n:]:
        ax.axis("off")
    for ax in axes[-1]:
        ax.set_xlabel("epoch", fontsize=7)
    for ax in axes[:, 0]:
        ax.set_ylabel("MSE (standardized)", fontsize=7)
    axes[0, 0].legend(fontsize=7)
    # fixed margins for the grid of small panels: tight_layout measured every tick label of 12 log axes
    # and was half of the report's time
    fig.subplots_adjust(left=0.3 / cols, right=0.99, bottom=0.35 / rows_, top=1 - 0.2 / rows_, wspace=0.45, hspace=0.6)
    path = out.figure("training_curves.png")
    fig.savefig(path, dpi=100)
    return [path]


def per_electrode(out: ReportDir, metrics: dict[str, dict]) -> list[Path]:
    """The mean error of each electrode, a bar a run: 2D runs left, 3D runs right."""
    if not metrics:
        return []
    fig = Figure(figsize=(11, 4.0))
    axes = fig.subplots(1, 2)
    for ax, target in zip(axes, ("2d", "3d")):
        sel = {k: m for k, m in metrics.items() if m["target"] == target}
        if not sel:
            ax.axis("off")
            continue
        ref = _reference(sel)
        names = list(next(iter(sel.values()))[ref]["per_electrode"])
        w = 0.8 / len(sel)
        for i, (k, m) in enumerate(sel.items()):
            vals = [(m.get(ref) or {}).get("per_electrode", {}).get(e) or 0 for e in names]
            ax.bar(np.arange(len(names)) + i * w, vals, w, label=k)
        ax.set_xticks(np.arange(len(names)) + 0.4 - w / 2, names)
        ax.set_ylabel(f"mean distance to {ref} (" + ("px" if target == "2d" else "mm") + ")")
        ax.set_title(f"per-electrode error, {target.upper()}")
        ax.legend(fontsize=6, ncol=3, loc="upper center", bbox_to_anchor=(0.5, -0.12), frameon=False)
    fig.subplots_adjust(left=0.06, right=0.99, bottom=0.22, top=0.92, wspace=0.18)  # tight_layout: a draw more
    path = out.figure("per_electrode.png")
    fig.savefig(path, dpi=100)
    return [path]


def qualitative(runs_dir: Path, out: ReportDir, metrics: dict, dataset_dir: Path, manual_path: Path,
                test_capture_dir: Path) -> list[Path]:
    """Paper Fig. 2: a cropped RGB test frame and its point cloud with manual (green), generated
    (red) and predicted (blue) electrodes; 2D from the best 2D run, 3D from the best 3D run."""
    best = {}
    for t in ("2d", "3d"):
        cand = {k: m for k, m in metrics.items() if m["target"] == t}
        if cand:
            ref = _reference(cand)
            best[t] = min(cand, key=lambda k: (cand[k].get(ref) or {}).get("mae", np.inf))
    if not best:
        return []
    ds = read_dataset(dataset_dir)
    meta = ds["meta"]
    el = electrode_index(meta["electrodes"])  # the paper's figure: the electrodes (not the fiducials learned too)
    names, frames = [meta["electrodes"][i] for i in el], meta["frames"]
    box = crop_box_of(meta)
    session = Path(test_capture_dir).name  # a test split of several sessions: a frame of the manual labels' one
    k = next((i for i, s in enumerate(row_sessions(meta)) if s == session), 0)
    fr = frames[k]

    def of_frame(pred: pd.DataFrame) -> pd.DataFrame:
        return pred[(pred["frame"] == fr) & ((pred["session"] == session) if "session" in pred else True)]

    manual = read_manual(manual_path) if Path(manual_path).exists() else pd.DataFrame()
    man = manual[manual["frame"] == fr].set_index("electrode") if len(manual) else pd.DataFrame()
    fig = Figure(figsize=(10, 4.4))
    if "2d" in best:
        ax = fig.add_subplot(1, 2, 1)
        img = np.asarray(ds["rgb"][k])
        s = meta["scale"]
        ax.imshow(img, extent=(-0.5 / s, (img.shape[1] - 0.5) / s, (img.shape[0] - 0.5) / s, -0.5 / s))
        pred = read_predictions(RunDir(runs_dir / best["2d"]).predictions, ["u", "v"])
        p = of_frame(pred).set_index("electrode").loc[names, ["u", "v"]].to_numpy() - box[:2]
        gen = np.asarray(ds["targets_2d"][k])[el]
        if len(man):
            mu = man[["u", "v"]].to_numpy() - box[:2]
            ax.scatter(mu[:, 0], mu[:, 1], marker="x", c="lime", s=40, label="manual")
        ax.scatter(gen[:, 0], gen[:, 1], marker="+", c="red", s=60, label="generated")
        ax.scatter(p[:, 0], p[:, 1], marker="o", facecolors="none", edgecolors="blue", s=40, label=f"predicted ({best['2d']})")
        ax.set_title(f"test frame {fr}, crop (px)")
        ax.legend(fontsize=7, loc="lower right")
    if "3d" in best:
        ax = fig.add_subplot(1, 2, 2, projection="3d")
        cam = read_camera(test_capture_dir).depth
        depth = read_depth(test_capture_dir, int(fr))
        cloud = cam.backproject(depth)[box[1] : box[1] + box[3], box[0] : box[0] + box[2]].reshape(-1, 3)
        cloud = cloud[np.isfinite(cloud).all(1)]
        gen3 = np.asarray(ds["targets_3d"][k])[el]
        near = cloud[np.linalg.norm(cloud - gen3.mean(0), axis=1) < 150][::3]
        ax.scatter(near[:, 0], near[:, 2], -near[:, 1], s=0.3, c="grey", alpha=0.4)
        pred3 = read_predictions(RunDir(runs_dir / best["3d"]).predictions, ["x", "y", "z"])
        p3 = of_frame(pred3).set_index("electrode").loc[names, ["x", "y", "z"]].to_numpy()
        shown = [near]
        for pts, c, lab in ((man[["x", "y", "z"]].to_numpy() if len(man) else np.zeros((0, 3)), "lime", "manual"),
                            (gen3, "red", "generated"), (p3, "blue", f"predicted ({best['3d']})")):
            if len(pts):
                ax.scatter(pts[:, 0], pts[:, 2], -pts[:, 1], s=30, c=c, label=lab, depthshade=False)
                shown.append(pts)
        # millimetres at the same scale on all three axes, so the scalp keeps its shape
        allp = np.concatenate(shown)
        ax.set_box_aspect(np.maximum(np.ptp(allp[:, [0, 2, 1]], axis=0), 1.0))
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("z (mm)")
        ax.set_zlabel("-y (mm)")
        ax.set_title("point cloud (K)")
        ax.legend(fontsize=7)
    # fixed margins: tight_layout drew the figure twice (the 3D axes' tick labels are most of the report's time)
    fig.subplots_adjust(left=0.05, right=0.97, bottom=0.08, top=0.92, wspace=0.1)
    path = out.figure("qualitative.png")
    fig.savefig(path, dpi=110)
    return [path]
