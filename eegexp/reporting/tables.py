"""Table 1 and the calibration table, from the runs' metrics and the label quality, as data and
typeset (Markdown, LaTeX, HTML) with the paper's numbers beside ours."""

from __future__ import annotations

import html

import numpy as np
import pandas as pd

METRICS = ["mae", "mae_std", "rmae_e3", "rmae_e3_std", "acc"]


def _metrics_row(m: dict | None) -> dict:
    if not m:
        return {k: np.nan for k in METRICS}
    return {"mae": m["mae"], "mae_std": m["mae_std"], "rmae_e3": 1e3 * m["rmae"] if m["rmae"] is not None else np.nan,
            "rmae_e3_std": 1e3 * m["rmae_std"] if m["rmae_std"] is not None else np.nan, "acc": m["acc"]}


def collect(metrics: dict[str, dict], quality: pd.DataFrame | None, grid=None,
            shorts: dict[str, str] | None = None) -> pd.DataFrame:
    """Our Table 1 as data: a row per (target, row) with gen_* and man_* metrics.

    ``metrics``: run name -> its metrics.json. ``grid`` (archs, modalities, targets): the rows in
    table order, archs outer, modalities inner; a run of the grid without metrics gives an empty
    row; runs outside the grid (any timm model) follow. ``shorts``: arch -> its short name
    (model.short, e.g. DN); a run's metrics.json carries its own.
    """
    runs = {(m["target"], m["arch"], m["modality"]): m for m in metrics.values()}
    shorts = dict(shorts or {})
    for m in metrics.values():
        shorts.setdefault(m["arch"], m.get("short") or m["arch"])
    rows = [(a, mod) for a in grid.archs for mod in grid.modalities] if grid is not None else []
    out = []
    for target in ("2d", "3d"):
        if quality is not None:
            q = quality[(quality["target"] == target) & (quality["reference"] == "manual")]
            if len(q):
                r = q.iloc[0]
                man = {"mae": r["mae"], "mae_std": r["mae_std"], "rmae": r["rmae"], "rmae_std": r["rmae_std"], "acc": r["acc"]}
                out.append({"target": target, "row": "Gen. Labels", "arch": "", "modality": "",
                            **{f"gen_{k}": np.nan for k in METRICS}, **{f"man_{k}": v for k, v in _metrics_row(man).items()}})
        in_grid = rows if grid is None or target in grid.targets else []
        order = in_grid + sorted((a, mod) for (t, a, mod) in runs if t == target and (a, mod) not in in_grid)
        for arch, mod in order:
            m = runs.get((target, arch, mod), {})
            out.append({"target": target, "row": f"{shorts.get(arch, arch)} {mod.upper()}", "arch": arch,
                        "modality": mod,
                        **{f"gen_{k}": v for k, v in _metrics_row(m.get("generated")).items()},
                        **{f"man_{k}": v for k, v in _metrics_row(m.get("manual")).items()}})
    return pd.DataFrame(out)


def _fmt(v, digits=2) -> str:
    return "-" if v is None or (isinstance(v, float) and not np.isfinite(v)) else f"{v:.{digits}f}"


def _value(row, group: str, kind: str) -> str | None:
    """One metric of a row as text (``"1.06 ± 0.76"``), None where it is missing."""
    if row is None:
        return None
    if kind == "acc":
        a = _fmt(row.get(f"{group}_acc"), 3)
        return None if a == "-" else a
    key, digits = ("mae", 2) if kind == "mae" else ("rmae_e3", 0)
    a, b = _fmt(row.get(f"{group}_{key}"), digits), _fmt(row.get(f"{group}_{key}_std"), digits)
    return None if a == "-" else f"{a} ± {b}"


def _best(block: pd.DataFrame, group: str) -> int | None:
    vals = block.loc[block["row"] != "Gen. Labels", f"{group}_mae"]
    vals = vals[np.isfinite(vals.astype(float))]
    return None if vals.empty else int(vals.astype(float).idxmin())


KINDS = ("mae", "rmae", "acc")
GROUPS = ("gen", "man")


def table_cells(table: pd.DataFrame, paper: pd.DataFrame) -> list[dict]:
    """Table 1 as a list of rows: block label (first row of a block), row name, and for each
    (group, metric) ours, the paper's, and whether it is the best MAE of its block."""
    pidx = paper.set_index(["target", "row"])
    out = []
    for target, block in table.groupby("target", sort=True):
        best = {g: _best(block, g) for g in GROUPS}
        for i, (idx, r) in enumerate(block.iterrows()):
            prow = pidx.loc[(target, r["row"])].to_dict() if (target, r["row"]) in pidx.index else None
            cells = []
            for g in GROUPS:
                for k in KINDS:
                    skip = r["row"] == "Gen. Labels" and g == "gen"  # the labels against themselves
                    cells.append({"ours": None if skip else _value(r, g, k),
                                  "paper": None if skip else _value(prow, g, k),
                                  "bold": best[g] == idx and k == "mae", "skip": skip})
            out.append({"target": target, "block": ("2D (px)" if target == "2d" else "3D (mm)") if i == 0 else "",
                        "block_size": len(block), "row": r["row"], "cells": cells})
    return out


def _cell_text(c: dict, fmt: str) -> str:
    if c["skip"]:
        return "-"
    ours, theirs = c["ours"] or "-", c["paper"] or "-"
    if fmt == "tex":
        ours, theirs = ours.replace("±", "\\pm"), theirs.replace("±", "\\pm")
        if ours != "-":
            ours = f"$\\bm{{{ours}}}$" if c["bold"] else f"${ours}$"
    elif fmt == "html":
        ours = f"<b>{ours}</b>" if c["bold"] and ours != "-" else ours
        return f'{ours} <span class="paper">({theirs})</span>'
    elif c["bold"] and ours != "-":
        ours = f"**{ours}**"
    return f"{ours} ({theirs})"


PAPER_SETTING = {"epochs": 300, "frames": 3000, "scale": 1.0}  # paper 2.3: 300 epochs, 3000 frames, full crop
PIPELINE_CHECK_EPOCHS = 5  # up to this many epochs a grid only shows that every stage runs


def training_note(summaries: dict[str, dict], scale: float, input_size: list[int]) -> str | None:
    """One plain sentence on how the grid's models were trained (from each run's ``train.json`` and
    the dataset's scale), saying so where that is far from the paper's setting: a grid of a few
    epochs is a pipeline check whose model numbers are not accuracy. None without summaries."""
    if not summaries:
        return None
    epochs = sorted({s["epochs"] for s in summaries.values()})
    frames = sorted({s["train_frames"] + s["val_frames"] for s in summaries.values()})
    pretrained = {s["pretrained"] for s in summaries.values()}
    span = lambda v: f"{v[0]}" if len(v) == 1 else f"{v[0]}-{v[-1]}"  # noqa: E731
    init = "ImageNet" if pretrained == {True} else "random" if pretrained == {False} else "ImageNet or random"
    facts = (f"the models were trained {span(epochs)} epochs on {span(frames)} frames at {scale:g}x the crop's "
             f"resolution ({input_size[1]}x{input_size[0]} px inputs) from {init} weights")
    paper = (f"the paper trained {PAPER_SETTING['epochs']} epochs on {PAPER_SETTING['frames']} frames at full "
             "resolution from ImageNet weights")
    if epochs[-1] <= PIPELINE_CHECK_EPOCHS:
        return (f"A pipeline check, not accuracy: {facts}. The model numbers show that every stage runs, not how "
                f"well the method works; {paper}. experiment=paper on a GPU gives real numbers (README).")
    if epochs[0] < PAPER_SETTING["epochs"] or frames[0] < PAPER_SETTING["frames"] or scale < 1 or init != "ImageNet":
        return f"Smaller than the paper's setting: {facts}; {paper}."
    return f"Trained as in the paper: {facts}."


TABLE_NOTE = ("Each cell: ours (the paper's). MAE in px (2D) or mm (3D); rMAE x 1e-3; the best MAE of each "
              "block in bold. Gen. Labels: the generated labels against the manual ones.")
HTML_STYLE = ("body{font-family:sans-serif;font-size:13px;margin:12px}table{border-collapse:collapse}"
              "th,td{border-bottom:1px solid #ccc;padding:3px 8px;text-align:right;white-space:nowrap}"
              "th{background:#f3f3f3;text-align:center}td.l,th.l{text-align:left}.paper{color:#888}caption{text-align:left;"
              "padding:6px 0;color:#444}tr.first td{border-top:2px solid #666}"
              "p.note{max-width:60em;padding:6px 10px;background:#fff3c4;border-left:4px solid #d4a72c}")


def render(table: pd.DataFrame, paper: pd.DataFrame, fmt: str = "md", note: str | None = None) -> str:
    """Table 1 as Markdown (``md``), LaTeX (``tex``) or a standalone HTML page (``html``); ``note``
    (:func:`training_note`) stands above the table in each."""
    rows = table_cells(table, paper)
    if fmt == "tex":
        lines = ["% eegexp: Table 1 regenerated from metrics.json; each cell: ours (paper)",
                 "\\begin{tabular}{l l l l l l l l}"]
        if note:
            tex = note.replace("\\", "").replace("&", "\\&").replace("%", "\\%").replace("_", "\\_")
            lines.append(f"\\multicolumn{{8}}{{p{{0.95\\linewidth}}}}{{\\emph{{{tex}}}}} \\\\ \\hline")
        lines += [" & & \\multicolumn{3}{c}{Generated Labels} & \\multicolumn{3}{c}{Manual Labels} \\\\",
                 " & & MAE & rMAE $(10^{-3})$ & aCC & MAE & rMAE $(10^{-3})$ & aCC \\\\ \\hline"]
        for j, r in enumerate(rows):
            head = f"\\multirow{{{r['block_size']}}}{{*}}{{{r['block']}}}" if r["block"] else ""
            lines.append(" & ".join([head, r["row"], *(_cell_text(c, fmt) for c in r["cells"])]) + " \\\\")
            if j + 1 == len(rows) or rows[j + 1]["block"]:
                lines.append("\\hline")
        lines.append("\\end{tabular}")
    elif fmt == "html":
        lines = ["<!doctype html><html><head><meta charset='utf-8'><title>eegexp Table 1</title>",
                 f"<style>{HTML_STYLE}</style></head><body>",
                 *([f"<p class='note'>{html.escape(note)}</p>"] if note else []),
                 f"<table><caption>{TABLE_NOTE}</caption>",
                 "<tr><th></th><th></th><th colspan=3>Generated labels</th><th colspan=3>Manual labels</th></tr>",
                 "<tr><th></th><th></th>" + "<th>MAE</th><th>rMAE (e-3)</th><th>aCC</th>" * 2 + "</tr>"]
        for r in rows:
            cls = ' class="first"' if r["block"] else ""
            lines.append(f"<tr{cls}><td class='l'><b>{r['block']}</b></td><td class='l'>{r['row']}</td>"
                         + "".join(f"<td>{_cell_text(c, fmt)}</td>" for c in r["cells"]) + "</tr>")
        lines.append("</table></body></html>")
    elif fmt == "md":
        lines = [*([f"**{note}**", ""] if note else []),
                 "| | | Generated: MAE | rMAE (e-3) | aCC | Manual: MAE | rMAE (e-3) | aCC |",
                 "|---|---|---|---|---|---|---|---|"]
        for r in rows:
            head = f"**{r['block']}**" if r["block"] else ""
            lines.append("| " + " | ".join([head, r["row"], *(_cell_text(c, fmt) for c in r["cells"])]) + " |")
        lines += ["", TABLE_NOTE]
    else:
        raise ValueError(f"render: unknown format {fmt!r} (md, tex, html)")
    return "\n".join(lines) + "\n"


def calibration_rows(rep: pd.DataFrame) -> list[list[str]]:
    rows = []
    for r in rep.itertuples():
        truth = (f"{r.truth_T_R_K_mm:.1f} / {r.truth_T_R_K_deg:.2f}" if hasattr(r, "truth_T_R_K_mm") else "-")
        rows.append([r.method, f"{r.position_mm_mean:.2f} ± {r.position_mm_std:.2f}",
                     f"{r.rotation_deg_mean:.2f} ± {r.rotation_deg_std:.2f}", f"{r.corner_px_mean:.2f}", truth,
                     "yes" if r.selected else ""])
    rows.append(["paper (QR24, real rig)", "3.91 ± 0.007", "0.78 ± 0.004", "", "", ""])
    return rows


CALIBRATION_HEAD = ["method", "held-out position (mm)", "held-out rotation (deg)", "corners (px)",
                    "T_R_K vs truth (mm / deg)", "selected"]


def calibration_md(rep: pd.DataFrame) -> str:
    lines = ["| " + " | ".join(CALIBRATION_HEAD) + " |", "|" + "---|" * len(CALIBRATION_HEAD)]
    lines += ["| " + " | ".join(r) + " |" for r in calibration_rows(rep)]
    return "\n".join(lines) + "\n"


def calibration_html(rep: pd.DataFrame) -> str:
    head = "".join(f"<th>{h}</th>" for h in CALIBRATION_HEAD)
    body = "".join("<tr>" + "".join(f"<td{' class=l' if i == 0 else ''}>{v}</td>" for i, v in enumerate(r))
                   + "</tr>" for r in calibration_rows(rep))
    return (f"<!doctype html><html><head><meta charset='utf-8'><title>eegexp calibration</title><style>{HTML_STYLE}"
            f"</style></head><body><table><caption>Hand-eye calibration on the held-out pairs</caption><tr>{head}</tr>"
            f"{body}</table></body></html>\n")


