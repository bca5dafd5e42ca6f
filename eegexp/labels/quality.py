"""How good the generated labels are (paper Table 1, "Gen. Labels" rows): the paper's metrics of
one table of electrode positions against others, in 2D (px) and 3D (mm in K)."""

from __future__ import annotations

import numpy as np
import pandas as pd

from ..core.data import COORDS, to_array
from ..core.metrics import regression_metrics


def quality_table(generated: pd.DataFrame, references: dict[str, pd.DataFrame], names: list[str]) -> pd.DataFrame:
    """Metrics of the generated labels against each reference table, for 2D and 3D."""
    frames = np.sort(generated["frame"].unique())
    rows = []
    for target, cols in COORDS.items():
        gen = to_array(generated, frames, names, cols)
        for ref_name, ref in references.items():
            if not set(cols) <= set(ref.columns):
                continue
            m = regression_metrics(gen, to_array(ref, frames, names, cols), names)
            rows.append({"target": target, "reference": ref_name, **{k: v for k, v in m.items() if k != "per_electrode"},
                         **{f"dist_{n}": v for n, v in m["per_electrode"].items()}})
    return pd.DataFrame(rows)


def frame_error_figure(methods: dict[str, pd.DataFrame], used: str, refs: dict, reg: pd.DataFrame,
                       names: list[str]):
    """Each test frame's mean electrode error (3D, mm) against the flange's rotation from the
    reference pose: the paper's labels and the used ones (and the flagged frames marked)."""
    from matplotlib.figure import Figure  # here: the quality table needs no matplotlib

    ref_name = "truth" if "truth" in refs else "manual"
    ref = refs[ref_name]
    frames = np.sort(methods[used]["frame"].unique())
    rot = reg.set_index("frame").loc[frames, "rotation_from_reference_deg"].to_numpy()
    flagged = ~reg.set_index("frame").loc[frames, "accepted"].to_numpy() & (reg["method"] != "none").any()
    truth = to_array(ref, frames, names, ["x", "y", "z"])
    fig = Figure(figsize=(6.4, 3.8))
    ax = fig.subplots()
    for name, style in dict.fromkeys([("paper", "o"), (used, "s" if used != "paper" else "o")]):
        if name not in methods:
            continue
        e = np.nanmean(np.linalg.norm(to_array(methods[name], frames, names, ["x", "y", "z"]) - truth, axis=-1), axis=1)
        ax.plot(rot, e, style, ms=3.5, alpha=0.7, label=f"{name}: mean {np.nanmean(e):.2f} mm")
        if name == used and flagged.any():
            ax.plot(rot[flagged], e[flagged], "x", color="k", ms=6, label=f"flagged (eq. (2) kept): {int(flagged.sum())}")
    ax.set_xlabel("flange rotation from the reference pose (deg)")
    ax.set_ylabel(f"mean 3D label error vs {ref_name} (mm)")
    ax.set_title(f"test frames: generated 3D labels against the {ref_name}", fontsize=10)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig
