"""The report's figures (matplotlib, no display), drawn from data: the grid's training curves,
per-electrode errors, and a qualitative test frame like the paper's Fig. 2. The report stage reads
their inputs and writes the figures; :class:`Drawing` runs the work in forked processes."""

from __future__ import annotations

import threading
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from multiprocessing import get_all_start_methods, get_context

import matplotlib
import matplotlib.ticker
import numpy as np
import pandas as pd
from matplotlib.figure import Figure  # no pyplot: no display, no global figure state, 0.3 s less import


def reference(runs: dict) -> str:
    """The labels the figures compare against: the manual ones where any run has them."""
    return "manual" if any(m.get("manual") for m in runs.values()) else "generated"


def best_runs(metrics: dict[str, dict]) -> dict[str, str]:
    """The run of least MAE of each target (2d, 3d) that has runs: the qualitative figure's."""
    best = {}
    for t in ("2d", "3d"):
        cand = {k: m for k, m in metrics.items() if m["target"] == t}
        if cand:
            ref = reference(cand)
            best[t] = min(cand, key=lambda k: (cand[k].get(ref) or {}).get("mae", np.inf))
    return best


@dataclass(frozen=True)
class QualitativeFrame:
    """What the qualitative figure shows of one test frame (empty arrays: none). 2D points are pixels
    of the crop, 3D points millimetres in K; ``cloud``: the crop's back-projected depth."""

    frame: int
    runs: dict[str, str]          # target -> the run whose predictions are shown
    rgb: np.ndarray | None        # the network's colour input (h, w, 3) at ``scale`` of the crop
    scale: float
    generated_2d: np.ndarray
    predicted_2d: np.ndarray
    manual_2d: np.ndarray
    cloud: np.ndarray | None
    generated_3d: np.ndarray
    predicted_3d: np.ndarray
    manual_3d: np.ndarray


class Drawing:
    """Tasks (each a function returning the paths it wrote) run in ``workers`` processes forked from
    this one, whose imports (matplotlib, pandas: most of a report job's start) they share. A fork is
    taken only while this process runs one thread; else, and with one worker, the functions run in
    this process when :meth:`wait` is called."""

    def __init__(self, tasks: list[tuple[Callable[..., list], tuple]], workers: int = 1):
        self._tasks = tasks
        self._pool = None
        if workers > 1 and threading.active_count() == 1 and "fork" in get_all_start_methods():
            self._pool = ProcessPoolExecutor(min(workers, len(tasks)), mp_context=get_context("fork"))
            try:
                self._pending = [self._pool.submit(fn, *args) for fn, args in tasks]
            except BaseException:
                self.cancel()
                raise

    def wait(self) -> list:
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


def training_curves(histories: dict[str, pd.DataFrame]) -> Figure | None:
    """Each run's training and validation loss per epoch (``histories``: run -> history.csv), a panel a run."""
    if not histories:
        return None
    n = len(histories)
    cols = min(6, n)
    rows_ = int(np.ceil(n / cols))
    fig = Figure(figsize=(2.6 * cols, 2.2 * rows_))
    axes = fig.subplots(rows_, cols, squeeze=False, sharey=False)
    for ax, (name, h) in zip(axes.ravel(), histories.items()):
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
    return fig


def per_electrode(metrics: dict[str, dict]) -> Figure | None:
    """The mean error of each electrode, a bar a run: 2D runs left, 3D runs right."""
    if not metrics:
        return None
    fig = Figure(figsize=(11, 4.0))
    axes = fig.subplots(1, 2)
    for ax, target in zip(axes, ("2d", "3d")):
        sel = {k: m for k, m in metrics.items() if m["target"] == target}
        if not sel:
            ax.axis("off")
            continue
        ref = reference(sel)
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
    return fig


def qualitative(f: QualitativeFrame) -> Figure:
    """Paper Fig. 2: a cropped RGB test frame and its point cloud with manual (green), generated
    (red) and predicted (blue) electrodes; 2D from the best 2D run, 3D from the best 3D run."""
    fig = Figure(figsize=(10, 4.4))
    if "2d" in f.runs:
        ax = fig.add_subplot(1, 2, 1)
        img, s = f.rgb, f.scale
        ax.imshow(img, extent=(-0.5 / s, (img.shape[1] - 0.5) / s, (img.shape[0] - 0.5) / s, -0.5 / s))
        if len(f.manual_2d):
            ax.scatter(f.manual_2d[:, 0], f.manual_2d[:, 1], marker="x", c="lime", s=40, label="manual")
        ax.scatter(f.generated_2d[:, 0], f.generated_2d[:, 1], marker="+", c="red", s=60, label="generated")
        ax.scatter(f.predicted_2d[:, 0], f.predicted_2d[:, 1], marker="o", facecolors="none", edgecolors="blue", s=40,
                   label=f"predicted ({f.runs['2d']})")
        ax.set_title(f"test frame {f.frame}, crop (px)")
        ax.legend(fontsize=7, loc="lower right")
    if "3d" in f.runs:
        ax = fig.add_subplot(1, 2, 2, projection="3d")
        near = f.cloud[np.linalg.norm(f.cloud - f.generated_3d.mean(0), axis=1) < 150][::3]
        ax.scatter(near[:, 0], near[:, 2], -near[:, 1], s=0.3, c="grey", alpha=0.4)
        shown = [near]
        for pts, c, lab in ((f.manual_3d, "lime", "manual"), (f.generated_3d, "red", "generated"),
                            (f.predicted_3d, "blue", f"predicted ({f.runs['3d']})")):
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
    return fig
