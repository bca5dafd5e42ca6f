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


def _cell(df_row, paper_row, group: str, kind: str, bold: bool, tex: bool) -> str:
    def pm(a, b, d):
        return f"{_fmt(a, d)} ± {_fmt(b, d)}" if not tex else f"{_fmt(a, d)} \\pm {_fmt(b, d)}"

    if kind == "mae":
        ours = pm(df_row[f"{group}_mae"], df_row[f"{group}_mae_std"], 2)
        theirs = pm(paper_row.get(f"{group}_mae"), paper_row.get(f"{group}_mae_std"), 2) if paper_row is not None else "-"
    elif kind == "rmae":
        ours = pm(df_row[f"{group}_rmae_e3"], df_row[f"{group}_rmae_e3_std"], 0)
        theirs = pm(paper_row.get(f"{group}_rmae_e3"), paper_row.get(f"{group}_rmae_e3_std"), 0) if paper_row is not None else "-"
    else:
        ours = _fmt(df_row[f"{group}_acc"], 3)
        theirs = _fmt(paper_row.get(f"{group}_acc"), 3) if paper_row is not None else "-"
    if "nan" in ours or ours.startswith("-"):
        ours = "-"
    if "nan" in theirs:
        theirs = "-"
    if bold and ours != "-":
        ours = f"$\\bm{{{ours}}}$" if tex else f"**{ours}**"
    elif tex and ours != "-":
        ours = f"${ours}$"
    return f"{ours} ({theirs})"


def _best(block: pd.DataFrame, group: str) -> int | None:
    vals = block.loc[block["row"] != "Gen. Labels", f"{group}_mae"]
    vals = vals[np.isfinite(vals.astype(float))]
    return None if vals.empty else int(vals.astype(float).idxmin())


def render(table: pd.DataFrame, paper: pd.DataFrame, tex: bool) -> str:
    """Table 1 as Markdown or LaTeX; each cell 'ours (paper)'."""
    pidx = paper.set_index(["target", "row"])
    kinds = ["mae", "rmae", "acc"]
    lines = []
    if tex:
        lines += ["% eegexp: Table 1 regenerated from metrics.json; each cell: ours (paper)",
                  "\\begin{tabular}{l l l l l l l l}",
                  " & & \\multicolumn{3}{c}{Generated Labels} & \\multicolumn{3}{c}{Manual Labels} \\\\",
                  " & & MAE & rMAE $(10^{-3})$ & aCC & MAE & rMAE $(10^{-3})$ & aCC \\\\ \\hline"]
    else:
        lines += ["| | | Generated: MAE | rMAE (e-3) | aCC | Manual: MAE | rMAE (e-3) | aCC |",
                  "|---|---|---|---|---|---|---|---|"]
    for target, block in table.groupby("target", sort=True):
        best = {g: _best(block, g) for g in ("gen", "man")}
        label = "2D (px)" if target == "2d" else "3D (mm)"
        for i, (idx, r) in enumerate(block.iterrows()):
            prow = pidx.loc[(target, r["row"])].to_dict() if (target, r["row"]) in pidx.index else None
            cells = [_cell(r, prow, g, k, best[g] == idx and k == "mae", tex) for g in ("gen", "man") for k in kinds]
            if r["row"] == "Gen. Labels":
                cells[:3] = ["-"] * 3
            head = (f"\\multirow{{{len(block)}}}{{*}}{{{label}}}" if tex else f"**{label}**") if i == 0 else ""
            lines.append((" & ".join([head, r["row"], *cells]) + " \\\\") if tex else ("| " + " | ".join([head, r["row"], *cells]) + " |"))
        if tex:
            lines.append("\\hline")
    if tex:
        lines.append("\\end{tabular}")
    else:
        lines += ["", "Each cell: ours (the paper's). MAE in px (2D) or mm (3D); rMAE x 1e-3; the best MAE of each "
                  "block in bold. Gen. Labels: the generated labels against the manual ones."]
    return "\n".join(lines) + "\n"


def calibration_md(rep: pd.DataFrame) -> str:
    lines = ["| method | held-out position (mm) | held-out rotation (deg) | corners (px) | T_R_K vs truth (mm / deg) | selected |",
             "|---|---|---|---|---|---|"]
    for r in rep.itertuples():
        truth = (f"{r.truth_T_R_K_mm:.1f} / {r.truth_T_R_K_deg:.2f}" if hasattr(r, "truth_T_R_K_mm") else "-")
        lines.append(f"| {r.method} | {r.position_mm_mean:.2f} ± {r.position_mm_std:.2f} | {r.rotation_deg_mean:.2f} ± "
                     f"{r.rotation_deg_std:.2f} | {r.corner_px_mean:.2f} | {truth} | {'yes' if r.selected else ''} |")
    lines.append("| paper (QR24, real rig) | 3.91 ± 0.007 | 0.78 ± 0.004 | | | |")
    return "\n".join(lines) + "\n"


def figures(runs_dir: Path, out: Path, cfg: DictConfig) -> list[Path]:
    """Training curves, per-electrode errors and the qualitative frame (paper Fig. 2)."""
    import matplotlib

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
            ax.set_title(name, fontsize=8)
            ax.tick_params(labelsize=7)
        for ax in axes.ravel()[n:]:
            ax.axis("off")
        axes[0, 0].legend(fontsize=7)
        fig.tight_layout()
        made.append(out / "training_curves.png")
        fig.savefig(made[-1], dpi=100)
        plt.close(fig)
    with_manual = {k: m for k, m in metrics.items() if m.get("manual")}
    if with_manual:
        fig, axes = plt.subplots(1, 2, figsize=(11, 3.4))
        for ax, target in zip(axes, ("2d", "3d")):
            sel = {k: m for k, m in with_manual.items() if m["target"] == target}
            if not sel:
                ax.axis("off")
                continue
            names = list(next(iter(sel.values()))["manual"]["per_electrode"])
            w = 0.8 / len(sel)
            for i, (k, m) in enumerate(sel.items()):
                ax.bar(np.arange(len(names)) + i * w, [m["manual"]["per_electrode"][e] or 0 for e in names], w, label=k)
            ax.set_xticks(np.arange(len(names)) + 0.4 - w / 2, names)
            ax.set_ylabel("mean distance to manual (" + ("px" if target == "2d" else "mm") + ")")
            ax.set_title(f"per-electrode error, {target.upper()}")
            ax.legend(fontsize=6)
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
        cand = {k: m for k, m in metrics.items() if m["target"] == t and m.get("manual")}
        if cand:
            best[t] = min(cand, key=lambda k: cand[k]["manual"]["mae"])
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
        for pts, c, lab in ((man[["x", "y", "z"]].to_numpy() if len(man) else np.zeros((0, 3)), "lime", "manual"),
                            (gen3, "red", "generated"), (p3, "blue", f"predicted ({best['3d']})")):
            if len(pts):
                ax.scatter(pts[:, 0], pts[:, 2], -pts[:, 1], s=30, c=c, label=lab, depthshade=False)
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
    atomic_write_text(out / "table1.md", render(table, paper, tex=False))
    atomic_write_text(out / "table1.tex", render(table, paper, tex=True))
    if Path(rc.calibration).exists():
        atomic_write_text(out / "calibration.md", calibration_md(read_csv(rc.calibration)))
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
