"""Figures shared by the stages and the report (matplotlib, no display needed)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402


def plot_histories(runs: dict[str, Path], out: str | Path, baselines: dict[str, float] | None = None) -> Path:
    """Training and validation loss per epoch of each run (one panel each), with the loss of
    predicting the training mean as a dashed line where given."""
    n = len(runs)
    fig, axes = plt.subplots(1, n, figsize=(4.2 * n, 3.2), squeeze=False)
    for ax, (name, folder) in zip(axes[0], runs.items()):
        h = pd.read_csv(Path(folder) / "history.csv")
        ax.plot(h["epoch"], h["train_loss"], "o-", label="train")
        ax.plot(h["epoch"], h["val_loss"], "s-", label="validation")
        if baselines and name in baselines:
            ax.axhline(baselines[name], ls="--", c="grey", label="predict the mean")
        ax.set_yscale("log")
        ax.set_xlabel("epoch")
        ax.set_ylabel("MSE (standardized targets)")
        ax.set_title(name)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
