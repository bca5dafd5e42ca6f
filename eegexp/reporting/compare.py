"""Studies side by side (``eegexp compare``): the config values that differ between them, and each run's
metrics with their differences from the first study's, like ``dvc exp show``. Data in, tables and text
out; the command (:mod:`eegexp.stages.compare`) reads the studies and writes the files."""

from __future__ import annotations

import html
import math

import pandas as pd

# what each run is compared on: (name, where in metrics.json or train.json, unit or "")
METRICS = (
    ("gen_mae", ("generated", "mae"), "unit"),
    ("gen_dist_mean", ("generated", "dist_mean"), "unit"),
    ("gen_acc", ("generated", "acc"), ""),
    ("man_mae", ("manual", "mae"), "unit"),
    ("fid_mae", ("fiducials", "mae"), "unit"),
    ("latency_ms", ("latency_ms", "cpu"), "ms"),
    ("best_epoch", ("train", "best_epoch"), ""),
    ("train_s", ("train", "seconds"), "s"),
)
LOWER_IS_BETTER = {"gen_mae", "gen_dist_mean", "man_mae", "fid_mae", "latency_ms", "train_s"}


def flatten(tree, prefix: str = "") -> dict[str, object]:
    """``{"a": {"b": 1}, "c": [1, 2]}`` -> ``{"a.b": 1, "c": [1, 2]}`` (lists stay values)."""
    if not isinstance(tree, dict):
        return {prefix: tree}
    out: dict[str, object] = {}
    for k, v in tree.items():
        out.update(flatten(v, f"{prefix}.{k}" if prefix else str(k)))
    return out


def config_differences(configs: dict[str, dict], ignore: tuple[str, ...] = ()) -> pd.DataFrame:
    """The keys whose values differ between the studies (``configs``: study -> its composed config), a row a
    key, a column a study ("-" where a study lacks the key); keys under ``ignore`` prefixes left out."""
    flat = {name: flatten(c) for name, c in configs.items()}
    keys = sorted({k for f in flat.values() for k in f})
    rows = []
    for k in keys:
        if any(k == p or k.startswith(p + ".") for p in ignore):
            continue
        values = [f.get(k, "-") for f in flat.values()]
        if any(repr(v) != repr(values[0]) for v in values[1:]):
            rows.append({"key": k, **{n: _show(v) for n, v in zip(flat, values)}})
    return pd.DataFrame(rows, columns=["key", *configs])


def metric_table(studies: dict[str, dict[str, dict]]) -> pd.DataFrame:
    """Each run's metrics in every study (``studies``: study -> run -> {"metrics": metrics.json, "train":
    train.json}), and each later study's difference from the first: a row a run and metric."""
    names = list(studies)
    runs = list(dict.fromkeys(r for s in studies.values() for r in s))
    rows = []
    for run in runs:
        for metric, (section, key), unit in METRICS:
            values = [_value(studies[n].get(run), section, key) for n in names]
            if all(v is None for v in values):
                continue
            m = next((studies[n][run]["metrics"] for n in names if run in studies[n]), {})
            row = {"run": run, "metric": metric, "unit": m.get("unit", "") if unit == "unit" else unit}
            row.update({n: v for n, v in zip(names, values)})
            for n, v in zip(names[1:], values[1:]):
                row[f"{n} - {names[0]}"] = v - values[0] if v is not None and values[0] is not None else None
            rows.append(row)
    return pd.DataFrame(rows, columns=["run", "metric", "unit", *names, *[f"{n} - {names[0]}" for n in names[1:]]])


def _value(run: dict | None, section: str, key: str):
    if run is None:
        return None
    src = run["train"] if section == "train" else run["metrics"].get(section)
    v = (src or {}).get(key)
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) else None


def _show(v) -> str:
    return "-" if v is None else str(v)


def _cell(v) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return ""
    return f"{v:.4g}" if isinstance(v, float) else str(v)


def render_md(names: list[str], configs: pd.DataFrame, metrics: pd.DataFrame) -> str:
    """Markdown: the studies, the config values that differ, the runs' metrics with their differences (a
    difference in **bold** where the later study is better: lower errors and times, higher correlation)."""
    out = ["# " + " vs ".join(names), ""]
    out += ["## Config values that differ", ""]
    if configs.empty:
        out += ["None: the studies ran the same config.", ""]
    else:
        out += [_md_table(configs.columns, [[_cell(v) for v in r] for r in configs.itertuples(index=False)]), ""]
    out += ["## Metrics of each run", ""]
    if metrics.empty:
        out += ["No run has metrics (evaluate the studies first).", ""]
        return "\n".join(out)
    diff_cols = [c for c in metrics.columns if " - " in c]
    rows = []
    for r in metrics.to_dict("records"):
        cells = [_cell(r[c]) for c in metrics.columns if c not in diff_cols]
        for c in diff_cols:
            d = r[c]
            better = d is not None and d != 0 and ((d < 0) == (r["metric"] in LOWER_IS_BETTER))
            cells.append(f"**{d:+.4g}**" if better else ("" if d is None else f"{d:+.4g}"))
        rows.append(cells)
    out += [_md_table(metrics.columns, rows), ""]
    return "\n".join(out)


def render_html(names: list[str], configs: pd.DataFrame, metrics: pd.DataFrame) -> str:
    """The same tables as a standalone HTML page."""
    title = html.escape(" vs ".join(names))
    parts = [f"<!doctype html><meta charset='utf-8'><title>{title}</title>",
             "<style>body{font-family:sans-serif}table{border-collapse:collapse}td,th{border:1px solid #ccc;"
             "padding:2px 6px;text-align:right}td:first-child,th:first-child{text-align:left}</style>",
             f"<h1>{title}</h1><h2>Config values that differ</h2>",
             configs.to_html(index=False, na_rep="", escape=True) if not configs.empty else "<p>None.</p>",
             "<h2>Metrics of each run</h2>",
             metrics.to_html(index=False, na_rep="", float_format=lambda v: f"{v:.4g}") if not metrics.empty
             else "<p>No run has metrics.</p>"]
    return "\n".join(parts) + "\n"


def _md_table(columns, rows) -> str:
    esc = [str(c).replace("|", "\\|") for c in columns]
    lines = ["| " + " | ".join(esc) + " |", "|" + "---|" * len(esc)]
    lines += ["| " + " | ".join(str(c).replace("|", "\\|") for c in r) + " |" for r in rows]
    return "\n".join(lines)
