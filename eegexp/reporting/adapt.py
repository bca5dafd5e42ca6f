"""Adaptation in the report: what each shift of the look costs the grid's runs, and how many manually
labelled frames of the shifted domain win it back (``adapt.md``, ``adapt.csv``, ``figures/adapt.png``).

Each error is the MAE per coordinate against the shifted test split's generated labels and, on the
simulator, against its true electrodes (a block each), with a 95 % interval that resamples its frames
(one session: the frames are what varies). A ratio's interval resamples both sides: on the same frames
(the same draws) where both runs are tested on one split, on their own frames where they are not (a
shift's split against the unshifted test split).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from .splits import LEVEL, N_BOOT, quantile_interval, resample

SOURCE = "source"  # the variant name of the grid's run unchanged (k = 0)


def frame_draws(n: int, seed: int, salt: int) -> np.ndarray:
    """(N_BOOT, n) frame indices drawn with replacement."""
    return np.stack(resample(np.zeros(n), np.random.default_rng([seed, salt]), N_BOOT))


def shift_table(errors: dict[str, dict[str, tuple[dict, np.ndarray]]], seed: int = 0) -> pd.DataFrame:
    """``errors``: split -> run -> (metrics, per-frame errors) of the grid's unadapted runs, the unshifted
    ``test`` split among them. A row per (split, run): its MAE with its interval and its ratio to the
    same run's on ``test`` (resampled independently)."""
    rows = []
    base = errors.get("test", {})
    for split, runs in errors.items():
        for run, (m, err) in runs.items():
            d = frame_draws(len(err), seed, 31)
            stats = err[d].mean(1)
            lo, hi = quantile_interval(stats)
            row = {"split": split, "run": run, "target": m["target"], "unit": m["unit"], "frames": len(err),
                   "mae": float(err.mean()), "mae_lo": lo, "mae_hi": hi, "vs_test": np.nan, "vs_test_lo": np.nan,
                   "vs_test_hi": np.nan}
            if run in base and split != "test":
                b = base[run][1]
                ratio = stats / b[frame_draws(len(b), seed, 37)].mean(1)
                row["vs_test"] = float(err.mean() / b.mean())
                row["vs_test_lo"], row["vs_test_hi"] = quantile_interval(ratio)
            rows.append(row)
    return pd.DataFrame(rows)


def curve_table(variants: dict[tuple[str, str], dict[str, tuple[dict, np.ndarray, dict]]], seed: int = 0) -> pd.DataFrame:
    """``variants``: (session, run) -> variant -> (metrics, per-frame errors, adapt record) on that session's
    test split, the source (:data:`SOURCE`, k 0) among them. A row per variant: its MAE with its interval,
    and (on the same resampled frames) its ratio to the reference's, the source's and, for an adapted run,
    the scratch run's of the same k."""
    rows = []
    for (session, run), vs in variants.items():
        n = len(next(iter(vs.values()))[1])
        d = frame_draws(n, seed, 41)
        stats = {v: err[d].mean(1) for v, (_, err, _) in vs.items()}
        ref = next((v for v, (_, _, a) in vs.items() if a.get("mode") == "reference"), None)
        for v, (m, err, a) in vs.items():
            mode, k = a.get("mode", SOURCE), a.get("k", 0)
            lo, hi = quantile_interval(stats[v])
            row = {"session": session, "run": run, "target": m["target"], "unit": m["unit"], "variant": v,
                   "mode": mode, "k": np.nan if k is None else k, "frames": n,
                   "frames_trained": a.get("frames_trained", 0),
                   "mae": float(err.mean()), "mae_lo": lo, "mae_hi": hi}
            scratch = f"scratch-k{k}" if mode == "adapted" else None
            for name, other in (("reference", ref), ("source", SOURCE if v != SOURCE and SOURCE in vs else None),
                                ("scratch", scratch if scratch in vs else None)):
                if other is None or other == v:
                    row[f"vs_{name}"], row[f"vs_{name}_lo"], row[f"vs_{name}_hi"] = np.nan, np.nan, np.nan
                    continue
                row[f"vs_{name}"] = float(err.mean() / vs[other][1].mean())
                row[f"vs_{name}_lo"], row[f"vs_{name}_hi"] = quantile_interval(stats[v] / stats[other])
            rows.append(row)
    return pd.DataFrame(rows)


def goals(curves: pd.DataFrame, k: int = 20) -> list[str]:
    """The adaptation goals at ``k`` frames (docs/results.md), one sentence per (session, run): the adapted run's ratios to the
    reference's (<= 1.5), the source's and the scratch run's (<= 0.5) errors, each with its interval."""
    out = []
    for (session, run), c in curves.groupby(["session", "run"], sort=False):
        a = c[(c["mode"] == "adapted") & (c["k"] == k)]
        if a.empty:
            continue
        r = a.iloc[0]
        parts = []
        for name, bound in (("reference", 1.5), ("source", 0.5), ("scratch", 0.5)):
            v = r[f"vs_{name}"]
            if np.isnan(v):
                continue
            met = "met" if r[f"vs_{name}_hi"] <= bound else ("likely" if v <= bound else "not met")
            parts.append(f"{v:.2f}x the {name}'s [{r[f'vs_{name}_lo']:.2f}, {r[f'vs_{name}_hi']:.2f}] "
                         f"(goal <= {bound}: {met})")
        out.append(f"{session}, {run}, k = {k}: adapted MAE {r['mae']:.2f} {r['unit']}, " + "; ".join(parts) + ".")
    return out


AGAINST = {"truth": "the simulator's true electrodes", "generated": "the generated labels"}


def render_md(shifts: pd.DataFrame, curves: pd.DataFrame) -> str:
    """Both tables and the goals, a block for each reference the errors are measured against (``against``:
    the generated labels, and on the simulator its truth)."""
    lines = ["# Adaptation: a shifted domain and a few hand-labelled frames", ""]
    order = [a for a in ("truth", "generated") if a in set(shifts.get("against", [])) | set(curves.get("against", []))]
    for against in order:
        sh = shifts[shifts["against"] == against] if len(shifts) else shifts
        cu = curves[curves["against"] == against] if len(curves) else curves
        lines += [f"## Against {AGAINST[against]}", "",
                  f"MAE per coordinate of the shifted test split's frames vs {AGAINST[against]}, with its "
                  f"{LEVEL:.0%} interval (frames resampled).", ""]
        lines += _shift_lines(sh) + _curve_lines(cu)
    return "\n".join(lines)


def _shift_lines(shifts: pd.DataFrame) -> list[str]:
    if not len(shifts):
        return []
    lines = ["### What each shift costs the unadapted runs", "",
             "| split | run | frames | MAE [interval] | x the unshifted test's [interval] |", "|---|---|---|---|---|"]
    for r in shifts.itertuples():
        ratio = "" if np.isnan(r.vs_test) else f"{r.vs_test:.2f} [{r.vs_test_lo:.2f}, {r.vs_test_hi:.2f}]"
        lines.append(f"| {r.split} | {r.run} | {r.frames} | {r.mae:.2f} {r.unit} [{r.mae_lo:.2f}, {r.mae_hi:.2f}] "
                     f"| {ratio} |")
    return lines + [""]


def _curve_lines(curves: pd.DataFrame) -> list[str]:
    if not len(curves):
        return []
    lines = ["### Labelled frames against error", "",
             "| session | run | variant | k | MAE [interval] | x reference | x source | x scratch (same k) |",
             "|---|---|---|---|---|---|---|---|"]

    def ratio(r, name):
        v = getattr(r, f"vs_{name}")
        return "" if np.isnan(v) else f"{v:.2f} [{getattr(r, f'vs_{name}_lo'):.2f}, {getattr(r, f'vs_{name}_hi'):.2f}]"

    for r in curves.itertuples():
        k = "all" if np.isnan(r.k) else int(r.k)
        lines.append(f"| {r.session} | {r.run} | {r.variant} | {k} | {r.mae:.2f} {r.unit} [{r.mae_lo:.2f}, "
                     f"{r.mae_hi:.2f}] | {ratio(r, 'reference')} | {ratio(r, 'source')} | {ratio(r, 'scratch')} |")
    return lines + ["", *[f"- {g}" for g in goals(curves)], ""]


def figure(curves: pd.DataFrame):
    """Error against k, a panel per (session, run), on a log scale: the adapted (from the source at k = 0)
    and the scratch runs' MAE with their intervals, the source and the reference as horizontal bands;
    against the truth where ``curves`` has it, else the generated labels."""
    from matplotlib.figure import Figure
    from matplotlib.ticker import FuncFormatter

    against = "truth" if "truth" in set(curves.get("against", [])) else "generated"
    if "against" in curves:
        curves = curves[curves["against"] == against]
    groups = list(curves.groupby(["session", "run"], sort=False))
    n_cols = min(4, max(1, len(groups)))  # a row of at most four panels (each shift adapted alone: ten)
    n_rows = -(-max(1, len(groups)) // n_cols)
    fig = Figure(figsize=(4.2 * n_cols, 3.4 * n_rows))
    axes = fig.subplots(n_rows, n_cols, squeeze=False).ravel()
    for ax in axes[len(groups):]:
        ax.set_visible(False)
    for ax, ((session, run), c) in zip(axes, groups):
        for mode, color in (("adapted", "C0"), ("scratch", "C1")):
            # the adapted curve starts at the source itself (k = 0: no frame yet)
            rows = c[c["mode"].isin([mode, SOURCE] if mode == "adapted" else [mode])].sort_values("k")
            if len(rows):
                ax.errorbar(rows["k"], rows["mae"], yerr=[rows["mae"] - rows["mae_lo"], rows["mae_hi"] - rows["mae"]],
                            marker="o", capsize=3, color=color, label=mode)
        for mode, color in ((SOURCE, "C3"), ("reference", "C2")):
            rows = c[c["mode"] == mode]
            if len(rows):
                r = rows.iloc[0]
                ax.axhline(r["mae"], color=color, lw=1, label="source (k = 0)" if mode == SOURCE else
                           f"reference ({r['frames_trained']} generated)" if "frames_trained" in r else mode)
                ax.axhspan(r["mae_lo"], r["mae_hi"], color=color, alpha=0.15)
        ax.set_yscale("log")  # the source's error is tens of times the others'
        ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
        ax.yaxis.set_minor_formatter(FuncFormatter(lambda v, _: f"{v:g}" if f"{v:g}"[0] in "235" else ""))
        ax.set_xlabel("manually labelled frames k")
        ax.set_ylabel(f"MAE vs {'the truth' if against == 'truth' else 'generated labels'} ({c['unit'].iloc[0]})")
        ax.set_title(f"{run} on {session}", fontsize=9)
        ax.legend(fontsize=7)
    fig.tight_layout()
    return fig
