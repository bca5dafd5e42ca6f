"""A subject's montage as a picture and a table: the electrodes on the head from above, the front and the
side, each with the views the fusion kept around it and its 95 % confidence radius; the fiducials."""

from __future__ import annotations

import numpy as np
import pandas as pd
from matplotlib.figure import Figure  # no pyplot: no display, no global figure state

VIEWS = (("top", 0, 1, "x", "y"), ("front", 0, 2, "x", "z"), ("side", 1, 2, "y", "z"))


def montage_figure(table: pd.DataFrame, views: np.ndarray, title: str, frame: str) -> Figure:
    """``table``: montage.csv's rows (name, kind, x, y, z, n_views, spread_mm, ci95_mm); ``views`` (V, 3) the
    kept views in the montage's frame; ``frame`` head or K (the axes' names)."""
    el = table[table["kind"] == "electrode"]
    fid = table[table["kind"] == "fiducial"]
    fig = Figure(figsize=(13, 4.8), layout="constrained")
    axes = fig.subplots(1, 3)
    spread = el["spread_mm"].to_numpy(float)
    vmax = float(np.nanmax(spread)) if np.isfinite(spread).any() else 1.0
    sc = None
    for ax, (name, a, b, la, lb) in zip(axes, VIEWS):
        if len(views):
            ax.scatter(views[:, a], views[:, b], s=5, c="0.6", lw=0, label="views kept")
        sc = ax.scatter(el[["x", "y", "z"]].to_numpy(float)[:, a], el[["x", "y", "z"]].to_numpy(float)[:, b],
                        c=np.nan_to_num(spread), cmap="viridis", vmin=0, vmax=max(vmax, 1e-6), s=36,
                        edgecolors="k", linewidths=0.5, zorder=3)
        for r in el.itertuples():
            p = (r.x, r.y, r.z)
            ax.annotate(r.name, (p[a], p[b]), xytext=(3, 3), textcoords="offset points", fontsize=7)
        if len(fid):
            fp = fid[["x", "y", "z"]].to_numpy(float)
            ax.scatter(fp[:, a], fp[:, b], marker="^", s=60, c="tab:red", zorder=4, label="fiducials")
            for n, p in zip(fid["name"], fp):
                ax.annotate(n, (p[a], p[b]), xytext=(3, -9), textcoords="offset points", fontsize=7, color="tab:red")
        ax.set_title(name)
        ax.set_xlabel(f"{la} (mm)")
        ax.set_ylabel(f"{lb} (mm)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="lower left", fontsize=7)
    fig.colorbar(sc, ax=axes, shrink=0.8, label="spread of the views (RMS, mm)")
    fig.suptitle(f"{title} ({'head frame, CapTrak' if frame == 'head' else 'K of the reference frame'})")
    return fig


def montage_markdown(table: pd.DataFrame, title: str, description: str) -> str:
    """The montage as a Markdown table (mm)."""
    lines = [f"# {title}", "", description, "",
             "| name | kind | x | y | z | views | rejected | spread (mm) | 95 % CI (mm) |", "|---|---|---|---|---|---|---|---|---|"]
    for r in table.itertuples():
        f = [f"{v:.1f}" if np.isfinite(v) else "n/a" for v in (r.x, r.y, r.z, r.spread_mm, r.ci95_mm)]
        lines.append(f"| {r.name} | {r.kind} | {f[0]} | {f[1]} | {f[2]} | {r.n_views} | {r.n_rejected} | {f[3]} | {f[4]} |")
    return "\n".join(lines) + "\n"
