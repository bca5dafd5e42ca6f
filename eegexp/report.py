"""Report stage (paper Table 1, Fig. 2): built only from cached artifacts, in seconds.

``python -m eegexp.report out_dir=results/tiny/report``

Reads every ``runs/*/metrics.json``, ``labels/quality.csv`` (the "Gen. Labels" rows) and
``calibration/report.csv``; writes ``table1.md``, ``table1.tex`` and ``table1.csv`` (the
paper's layout: a 2D and a 3D block, the Gen. Labels row first, then DN / SR x RGB / RGBD /
D, generated and manual column groups, the best MAE of each block in bold, the paper's own
numbers beside ours), ``calibration.md``, ``latency.csv`` and figures in ``figures/``:
the training curves of the grid, per-electrode errors, and a qualitative frame like the
paper's Fig. 2 (manual green, generated red, predicted blue; in 2D and in 3D).
"""

from __future__ import annotations

import json
import logging
from importlib import resources
from pathlib import Path

import hydra
import numpy as np
import pandas as pd
from omegaconf import DictConfig

from .app import CONF_PATH, run_stage
from .errors import ArtifactError
from .io import atomic_write_text, read_csv, write_csv

log = logging.getLogger("eegexp.report")

ROW_ORDER = [("densenet121", "rgb"), ("densenet121", "rgbd"), ("densenet121", "d"),
             ("seresnext50", "rgb"), ("seresnext50", "rgbd"), ("seresnext50", "d")]
SHORT = {"densenet121": "DN", "seresnext50": "SR"}
METRICS = ["mae", "mae_std", "rmae_e3", "rmae_e3_std", "acc"]


def paper_table() -> pd.DataFrame:
    """The paper's Table 1, shipped as data (eegexp/data/paper_table1.csv)."""
    with resources.files("eegexp").joinpath("data/paper_table1.csv").open() as f:
        return pd.read_csv(f)


def _metrics_row(m: dict | None) -> dict:
    if not m:
        return {k: np.nan for k in METRICS}
    return {"mae": m["mae"], "mae_std": m["mae_std"], "rmae_e3": 1e3 * m["rmae"] if m["rmae"] is not None else np.nan,
            "rmae_e3_std": 1e3 * m["rmae_std"] if m["rmae_std"] is not None else np.nan, "acc": m["acc"]}


def check_grid(runs_dir: Path, grid, allow_missing: bool) -> None:
    """Every run of the configured grid must have its metrics.json: a missing one is an error
    naming it, or with ``report.allow_missing`` a warning and an empty row."""
    missing = [f"{a}-{m}-{t}" for a in grid.archs for m in grid.modalities for t in grid.targets
               if not (runs_dir / f"{a}-{m}-{t}" / "metrics.json").exists()]
    if missing and not allow_missing:
        raise ArtifactError(
            f"{runs_dir}: no metrics.json for run(s) {missing}; evaluate them, or set report.allow_missing=true "
            "to show them as empty rows"
        )
    for name in missing:
        log.warning("run %s has no metrics.json: its row of Table 1 stays empty", name)


def collect(runs_dir: Path, quality: pd.DataFrame | None, grid=None) -> pd.DataFrame:
    """Our Table 1 as data: a row per (target, row) with gen_* and man_* metrics; runs of the
    grid without metrics get an empty row."""
    runs = {}
    for p in sorted(runs_dir.glob("*/metrics.json")):
        m = json.loads(p.read_text())
        runs[(m["target"], m["arch"], m["modality"])] = m
    if grid is not None:
        for a in grid.archs:
            for mod in grid.modalities:
                for t in grid.targets:
                    runs.setdefault((t, a, mod), {"arch": a, "modality": mod, "target": t})
    rows = []
    for target in ("2d", "3d"):
        if quality is not None:
            q = quality[(quality["target"] == target) & (quality["reference"] == "manual")]
            if len(q):
                r = q.iloc[0]
                man = {"mae": r["mae"], "mae_std": r["mae_std"], "rmae": r["rmae"], "rmae_std": r["rmae_std"], "acc": r["acc"]}
                rows.append({"target": target, "row": "Gen. Labels", "arch": "", "modality": "",
                             **{f"gen_{k}": np.nan for k in METRICS}, **{f"man_{k}": v for k, v in _metrics_row(man).items()}})
        for arch, mod in ROW_ORDER:
            m = runs.get((target, arch, mod))
            if m is None:
                continue
            rows.append({"target": target, "row": f"{SHORT.get(arch, arch)} {mod.upper()}", "arch": arch, "modality": mod,
                         **{f"gen_{k}": v for k, v in _metrics_row(m.get("generated")).items()},
                         **{f"man_{k}": v for k, v in _metrics_row(m.get("manual")).items()}})
        # runs of other architectures (any timm model) follow the paper's rows
        for (t, arch, mod), m in runs.items():
            if t == target and (arch, mod) not in ROW_ORDER:
                rows.append({"target": target, "row": f"{arch} {mod.upper()}", "arch": arch, "modality": mod,
                             **{f"gen_{k}": v for k, v in _metrics_row(m.get("generated")).items()},
                             **{f"man_{k}": v for k, v in _metrics_row(m.get("manual")).items()}})
    return pd.DataFrame(rows)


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


TABLE_NOTE = ("Each cell: ours (the paper's). MAE in px (2D) or mm (3D); rMAE x 1e-3; the best MAE of each "
              "block in bold. Gen. Labels: the generated labels against the manual ones.")
HTML_STYLE = ("body{font-family:sans-serif;font-size:13px;margin:12px}table{border-collapse:collapse}"
              "th,td{border-bottom:1px solid #ccc;padding:3px 8px;text-align:right;white-space:nowrap}"
              "th{background:#f3f3f3;text-align:center}td.l,th.l{text-align:left}.paper{color:#888}caption{text-align:left;"
              "padding:6px 0;color:#444}tr.first td{border-top:2px solid #666}")


def render(table: pd.DataFrame, paper: pd.DataFrame, fmt: str = "md") -> str:
    """Table 1 as Markdown (``md``), LaTeX (``tex``) or a standalone HTML page (``html``)."""
    rows = table_cells(table, paper)
    if fmt == "tex":
        lines = ["% eegexp: Table 1 regenerated from metrics.json; each cell: ours (paper)",
                 "\\begin{tabular}{l l l l l l l l}",
                 " & & \\multicolumn{3}{c}{Generated Labels} & \\multicolumn{3}{c}{Manual Labels} \\\\",
                 " & & MAE & rMAE $(10^{-3})$ & aCC & MAE & rMAE $(10^{-3})$ & aCC \\\\ \\hline"]
        for j, r in enumerate(rows):
            head = f"\\multirow{{{r['block_size']}}}{{*}}{{{r['block']}}}" if r["block"] else ""
            lines.append(" & ".join([head, r["row"], *(_cell_text(c, fmt) for c in r["cells"])]) + " \\\\")
            if j + 1 == len(rows) or rows[j + 1]["block"]:
                lines.append("\\hline")
        lines.append("\\end{tabular}")
    elif fmt == "html":
        lines = ["<!doctype html><html><head><meta charset='utf-8'><title>eegexp Table 1</title>",
                 f"<style>{HTML_STYLE}</style></head><body><table>", f"<caption>{TABLE_NOTE}</caption>",
                 "<tr><th></th><th></th><th colspan=3>Generated labels</th><th colspan=3>Manual labels</th></tr>",
                 "<tr><th></th><th></th>" + "<th>MAE</th><th>rMAE (e-3)</th><th>aCC</th>" * 2 + "</tr>"]
        for r in rows:
            cls = ' class="first"' if r["block"] else ""
            lines.append(f"<tr{cls}><td class='l'><b>{r['block']}</b></td><td class='l'>{r['row']}</td>"
                         + "".join(f"<td>{_cell_text(c, fmt)}</td>" for c in r["cells"]) + "</tr>")
        lines.append("</table></body></html>")
    elif fmt == "md":
        lines = ["| | | Generated: MAE | rMAE (e-3) | aCC | Manual: MAE | rMAE (e-3) | aCC |",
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


def _reference(runs: dict) -> str:
    """The labels the figures compare against: the manual ones where any run has them."""
    return "manual" if any(m.get("manual") for m in runs.values()) else "generated"


def figures(runs_dir: Path, out: Path, cfg: DictConfig) -> list[Path]:
    """Training curves, per-electrode errors and the qualitative frame (paper Fig. 2)."""
    import matplotlib
    import matplotlib.ticker

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    made = []
    metrics = {p.parent.name: json.loads(p.read_text()) for p in sorted(runs_dir.glob("*/metrics.json"))}
    hist = {name: runs_dir / name for name in metrics if (runs_dir / name / "history.csv").exists()}
    if hist:
        n = len(hist)
        cols = min(6, n)
        rows_ = int(np.ceil(n / cols))
        fig, axes = plt.subplots(rows_, cols, figsize=(2.6 * cols, 2.2 * rows_), squeeze=False, sharey=False)
        for ax, (name, folder) in zip(axes.ravel(), hist.items()):
            h = pd.read_csv(folder / "history.csv")
            ax.plot(h["epoch"], h["train_loss"], "-", label="train")
            ax.plot(h["epoch"], h["val_loss"], "-", label="val")
            ax.set_yscale("log")
            ax.yaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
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
        fig.tight_layout()
        made.append(out / "training_curves.png")
        fig.savefig(made[-1], dpi=100)
        plt.close(fig)
    if metrics:
        fig, axes = plt.subplots(1, 2, figsize=(11, 4.0))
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
        fig.tight_layout()
        made.append(out / "per_electrode.png")
        fig.savefig(made[-1], dpi=100)
        plt.close(fig)
    made += qualitative(runs_dir, out, metrics, cfg)
    return made


def qualitative(runs_dir: Path, out: Path, metrics: dict, cfg: DictConfig) -> list[Path]:
    """Paper Fig. 2: a cropped RGB test frame and its point cloud with manual (green), generated
    (red) and predicted (blue) electrodes; 2D from the best 2D run, 3D from the best 3D run."""
    import matplotlib.pyplot as plt

    from .camera import RGBDCamera
    from .dataset import load_dataset

    best = {}
    for t in ("2d", "3d"):
        cand = {k: m for k, m in metrics.items() if m["target"] == t}
        if cand:
            ref = _reference(cand)
            best[t] = min(cand, key=lambda k: (cand[k].get(ref) or {}).get("mae", np.inf))
    if not best:
        return []
    ds = load_dataset(cfg.evaluate.dataset_dir)
    meta = ds["meta"]
    names, frames = meta["electrodes"], meta["frames"]
    b = meta["crop_box"]
    box = (b["u0"], b["v0"], b["width"], b["height"])
    k = 0
    fr = frames[k]
    manual = pd.read_csv(cfg.evaluate.manual) if Path(cfg.evaluate.manual).exists() else pd.DataFrame()
    man = manual[manual["frame"] == fr].set_index("electrode") if len(manual) else pd.DataFrame()
    fig = plt.figure(figsize=(10, 4.4))
    if "2d" in best:
        ax = fig.add_subplot(1, 2, 1)
        img = np.asarray(ds["rgb"][k])
        s = meta["scale"]
        ax.imshow(img, extent=(-0.5 / s, (img.shape[1] - 0.5) / s, (img.shape[0] - 0.5) / s, -0.5 / s))
        pred = pd.read_parquet(runs_dir / best["2d"] / "predictions.parquet")
        p = pred[pred["frame"] == fr].set_index("electrode").loc[names, ["u", "v"]].to_numpy() - box[:2]
        gen = np.asarray(ds["targets_2d"][k])
        if len(man):
            mu = man[["u", "v"]].to_numpy() - box[:2]
            ax.scatter(mu[:, 0], mu[:, 1], marker="x", c="lime", s=40, label="manual")
        ax.scatter(gen[:, 0], gen[:, 1], marker="+", c="red", s=60, label="generated")
        ax.scatter(p[:, 0], p[:, 1], marker="o", facecolors="none", edgecolors="blue", s=40, label=f"predicted ({best['2d']})")
        ax.set_title(f"test frame {fr}, crop (px)")
        ax.legend(fontsize=7, loc="lower right")
    if "3d" in best:
        ax = fig.add_subplot(1, 2, 2, projection="3d")
        cap = Path(cfg.labels.manual_capture_dir)
        cam = RGBDCamera.load(cap / "camera.json").depth
        from .capture import frame_paths
        from .io import read_png

        depth = read_png(frame_paths(cap, int(fr))[1], color=False)
        cloud = cam.backproject(depth)[box[1] : box[1] + box[3], box[0] : box[0] + box[2]].reshape(-1, 3)
        cloud = cloud[np.isfinite(cloud).all(1)]
        gen3 = np.asarray(ds["targets_3d"][k])
        near = cloud[np.linalg.norm(cloud - gen3.mean(0), axis=1) < 150][::3]
        ax.scatter(near[:, 0], near[:, 2], -near[:, 1], s=0.3, c="grey", alpha=0.4)
        pred3 = pd.read_parquet(runs_dir / best["3d"] / "predictions.parquet")
        p3 = pred3[pred3["frame"] == fr].set_index("electrode").loc[names, ["x", "y", "z"]].to_numpy()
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
    fig.tight_layout()
    path = out / "qualitative.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return [path]


def report(cfg: DictConfig, progress: bool = True) -> Path:
    rc = cfg.report
    out = Path(cfg.out_dir)
    runs_dir = Path(rc.runs_dir)
    if not any(runs_dir.glob("*/metrics.json")):
        raise ArtifactError(f"{runs_dir}: no */metrics.json (run the evaluate stage)")
    check_grid(runs_dir, cfg.grid, bool(rc.allow_missing))
    quality = read_csv(rc.label_quality) if Path(rc.label_quality).exists() else None
    table = collect(runs_dir, quality, cfg.grid)
    paper = paper_table()
    merged = table.merge(paper.drop(columns=["arch", "modality"]), on=["target", "row"], how="left",
                         suffixes=("", "_paper"))
    paper_cols = {c: f"paper_{c}" for c in paper.columns if c.startswith(("gen_", "man_"))}
    merged = merged.rename(columns={f"{c}_paper": v for c, v in paper_cols.items()})
    (out / "figures").mkdir(parents=True, exist_ok=True)
    write_csv(out / "table1.csv", merged)
    for fmt in ("md", "tex", "html"):
        atomic_write_text(out / f"table1.{fmt}", render(table, paper, fmt))
    if Path(rc.calibration).exists():
        rep = read_csv(rc.calibration)
        atomic_write_text(out / "calibration.md", calibration_md(rep))
        atomic_write_text(out / "calibration.html", calibration_html(rep))
    lat = [{"run": p.parent.name, **{f"ms_{d}": v for d, v in json.loads(p.read_text()).get("latency_ms", {}).items()}}
           for p in sorted(runs_dir.glob("*/metrics.json"))]
    write_csv(out / "latency.csv", pd.DataFrame(lat))
    made = figures(runs_dir, out / "figures", cfg)
    log.info("report: Table 1 with %d rows, %d figures -> %s", len(table), len(made), out)
    return out


@hydra.main(version_base="1.3", config_path=CONF_PATH, config_name="config")
def main(cfg: DictConfig) -> None:
    run_stage("report", report, cfg)


if __name__ == "__main__":
    main()
