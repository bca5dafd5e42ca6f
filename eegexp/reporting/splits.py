"""The test splits side by side: a Table-1-like block per split (the seen phantoms' test
sessions, the unseen phantoms, ...), each MAE with a bootstrap interval, the per-phantom MAEs, the
modalities compared on the same frames, and the per-electrode errors.

The intervals resample the split's phantoms (sessions) and then the frames within each, so they
hold the spread between heads as well as between frames. With two unseen phantoms that spread is
poorly known: the interval says so by being wide, not by being exact.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ..artifacts.dataset import row_sessions
from ..core.data import electrode_index
from ..learn.data import dataset_window

N_BOOT = 2000
LEVEL = 0.95


def frame_errors(pred: pd.DataFrame, ds: dict, target: str, against: np.ndarray | None = None
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Per row of the dataset ``ds``: the MAE of a run's predictions (its ``predictions`` table, image
    px or mm in K) against the generated labels (or ``against``: (rows, N, k) in the same units, the
    simulator's truth), and the row's session. 2D errors are in the network's
    units, as the metrics' are: the pixels of the train camera's crop, which are the session camera's
    image pixels but where the session is of another camera (the dataset's ``camera_transfer``)."""
    meta = ds["meta"]
    names, frames, sessions = meta["electrodes"], meta["frames"], row_sessions(meta)
    el = electrode_index(names)  # the fiducials a model learned beside them are not counted
    cols = ["u", "v"] if target == "2d" else ["x", "y", "z"]
    key = ["session", "frame", "electrode"] if "session" in pred else ["frame", "electrode"]
    p = pred.set_index(key)[cols]
    idx = [(s, f, e) if len(key) == 3 else (f, e) for s, f in zip(sessions, frames) for e in names]
    got = p.reindex(pd.MultiIndex.from_tuples(idx, names=key)).to_numpy(float).reshape(len(frames), len(names), -1)
    truth = np.asarray(ds[f"targets_{target}"] if against is None else against, dtype=float)
    if target == "2d":
        got = dataset_window(meta).to_crop(got)
    return np.nanmean(np.abs(got - truth)[:, el], axis=(1, 2)), np.asarray(sessions)


def resample(sessions: np.ndarray, rng: np.random.Generator, n: int) -> list[np.ndarray]:
    """``n`` bootstrap index sets: the sessions drawn with replacement, then each one's rows."""
    groups = [np.flatnonzero(sessions == s) for s in np.unique(sessions)]
    out = []
    for _ in range(n):
        picked = rng.integers(len(groups), size=len(groups))
        out.append(np.concatenate([rng.choice(groups[g], size=len(groups[g])) for g in picked]))
    return out


def quantile_interval(stats: np.ndarray) -> tuple[float, float]:
    """The central :data:`LEVEL` interval of bootstrap statistics."""
    lo, hi = np.quantile(stats, [(1 - LEVEL) / 2, (1 + LEVEL) / 2])
    return float(lo), float(hi)


def interval(values: np.ndarray, draws: list[np.ndarray]) -> tuple[float, float]:
    return quantile_interval(np.array([values[d].mean() for d in draws]))


def split_tables(blocks: dict[str, dict], seed: int = 0) -> tuple[pd.DataFrame, pd.DataFrame]:
    """``blocks``: split -> {"unseen": bool, "runs": {run: (metrics, per-frame errors, sessions)}}.
    Returns a row per (split, run) and, per (split, target, arch), each modality against the block's
    every pair of modalities on the same bootstrap draws (the better one first): the MAE difference and
    how often the better one stays better."""
    rows, comparisons = [], []
    for split, b in blocks.items():
        runs = b["runs"]
        if not runs:
            continue
        sessions = next(iter(runs.values()))[2]
        draws = resample(sessions, np.random.default_rng([seed, 18]), N_BOOT)
        for name, (m, err, _) in runs.items():
            g = m["generated"]
            lo, hi = interval(err, draws)
            per = m.get("per_session") or {}
            rows.append({"split": split, "phantoms": "unseen" if b["unseen"] else "seen", "run": name,
                         "arch": m["arch"], "short": m.get("short") or m["arch"], "modality": m["modality"],
                         "target": m["target"], "unit": m["unit"], "frames": len(err),
                         "n_phantoms": len(np.unique(sessions)), "mae": g["mae"], "mae_lo": lo, "mae_hi": hi,
                         "mae_std": g["mae_std"], "rmae_e3": 1e3 * g["rmae"] if g["rmae"] is not None else np.nan,
                         "acc": g["acc"], "dist_mean": g["dist_mean"], "dist_p95": g["dist_p95"],
                         "per_phantom": "; ".join(f"{s} {v['mae']:.2f}" for s, v in sorted(per.items()))})
        by = {}
        for m, err, _ in runs.values():
            by.setdefault((m["target"], m["arch"]), []).append((m["modality"], err))
        for (target, arch), mods in by.items():
            mods = sorted(mods, key=lambda t: t[1].mean())  # best first
            for i, (better, b_err) in enumerate(mods):
                for worse, w_err in mods[i + 1:]:
                    diff = w_err - b_err
                    stats = np.array([diff[d].mean() for d in draws])
                    lo, hi = quantile_interval(stats)
                    comparisons.append({"split": split, "target": target, "arch": arch, "best": mods[0][0],
                                        "better": better, "other": worse, "diff": float(diff.mean()),
                                        "diff_lo": lo, "diff_hi": hi, "p_best": float(np.mean(stats > 0))})
    return pd.DataFrame(rows), pd.DataFrame(comparisons)


def verdict(comparisons: pd.DataFrame, table: pd.DataFrame) -> list[str]:
    """One sentence per (split, target, arch): which input did best, and each pair of inputs compared on
    the same resamples: by how much, and how sure."""
    out = []
    for (split, target, arch), c in comparisons.groupby(["split", "target", "arch"], sort=False):
        unit = table.loc[(table["split"] == split) & (table["target"] == target), "unit"].iloc[0]
        parts = []
        for r in c.itertuples():
            sure = "clearly" if r.diff_lo > 0 else "not clearly"
            parts.append(f"{r.better.upper()} {sure} better than {r.other.upper()} (by {r.diff:.2f} {unit}, "
                         f"{LEVEL:.0%} interval {r.diff_lo:.2f} to {r.diff_hi:.2f}; better in {r.p_best:.0%} of "
                         "the resamples)")
        out.append(f"{split}, {target.upper()}, {arch}: {c['best'].iloc[0].upper()} did best; " + "; ".join(parts) + ".")
    return out


def figure(table: pd.DataFrame):
    """Each input's MAE on every test split, with its interval: a panel per target (2D px, 3D mm)."""
    from matplotlib.figure import Figure

    targets = [t for t in ("2d", "3d") if (table["target"] == t).any()]
    fig = Figure(figsize=(4.2 * len(targets), 3.4))
    axes = fig.subplots(1, len(targets), squeeze=False)[0]
    splits = list(dict.fromkeys(table["split"]))
    for ax, target in zip(axes, targets):
        block = table[table["target"] == target]
        block = block.assign(label=block["short"] + " " + block["modality"].str.upper())
        runs = list(dict.fromkeys(block["label"]))
        w = 0.8 / len(splits)
        for i, split in enumerate(splits):
            rows = block[block["split"] == split].set_index("label").reindex(runs)
            x = np.arange(len(runs)) + (i - (len(splits) - 1) / 2) * w
            # clipped: the MAE of all values, and the interval resamples per-frame means (equal where
            # every frame has as many labels)
            err = np.clip(np.vstack([rows["mae"] - rows["mae_lo"], rows["mae_hi"] - rows["mae"]]), 0, None)
            kind = rows["phantoms"].dropna().iloc[0] if rows["phantoms"].notna().any() else ""
            ax.bar(x, rows["mae"], w, yerr=err, capsize=3, label=f"{split} ({kind})")
        ax.set_xticks(np.arange(len(runs)), runs)
        ax.set_ylabel("MAE vs generated labels (" + ("px" if target == "2d" else "mm") + ")")
        ax.set_title(f"{target.upper()}: seen and unseen phantoms")
        ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def render_md(table: pd.DataFrame, comparisons: pd.DataFrame, per_electrode: dict[str, dict[str, dict]],
              note: str | None = None) -> str:
    """The blocks as Markdown: a table per split, the verdict, and per-electrode errors."""
    lines = ["# Test splits: seen and unseen phantoms", ""]
    if note:
        lines += [f"**{note}**", ""]
    lines += [f"MAE per coordinate vs the generated labels, with its {LEVEL:.0%} bootstrap interval (phantoms "
              "resampled, then frames); per phantom: each session's MAE.", ""]
    for split, block in table.groupby("split", sort=False):
        kind = block["phantoms"].iloc[0]
        lines += [f"## {split} ({kind} phantoms: {block['n_phantoms'].iloc[0]}, {block['frames'].iloc[0]} frames)", "",
                  "| target | run | MAE [interval] | rMAE (e-3) | aCC | dist mean | dist p95 | per phantom |",
                  "|---|---|---|---|---|---|---|---|"]
        for r in block.itertuples():
            lines.append(f"| {r.target.upper()} ({r.unit}) | {r.short} {r.modality.upper()} | {r.mae:.2f} "
                         f"[{r.mae_lo:.2f}, {r.mae_hi:.2f}] | {r.rmae_e3:.0f} | {r.acc:.3f} | {r.dist_mean:.2f} | "
                         f"{r.dist_p95:.2f} | {r.per_phantom} |")
        lines.append("")
    if len(comparisons):
        lines += ["## Which input generalizes", "", *[f"- {v}" for v in verdict(comparisons, table)], ""]
    for split, runs in per_electrode.items():
        if not runs:
            continue
        names = list(next(iter(runs.values())))
        lines += [f"## Per-electrode error, {split} (mean distance; px for 2D runs, mm for 3D)", "",
                  "| electrode | " + " | ".join(runs) + " |", "|---|" + "---|" * len(runs)]
        for e in names:
            lines.append(f"| {e} | " + " | ".join(f"{runs[r].get(e, float('nan')):.2f}" for r in runs) + " |")
        lines.append("")
    return "\n".join(lines)
