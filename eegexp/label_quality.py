"""Label quality (paper Table 1, "Gen. Labels" rows): the generated labels of the test frames
against the manual labels, and on the simulator against the truth.

``python -m eegexp.label_quality out_dir=results/tiny/labels``

Writes ``labels/quality.csv``: a row per (target, reference) with the paper's metrics (MAE
and its std, rMAE and its std, aCC) and the mean and 95th-percentile Euclidean distance.
Pixel labels compare in px, 3D labels in mm (K).
"""

from __future__ import annotations

import logging
from pathlib import Path

import hydra
import numpy as np
import pandas as pd
from omegaconf import DictConfig

from .app import CONF_PATH, run_stage
from .errors import ArtifactError
from .io import read_csv, write_csv
from .metrics import regression_metrics

log = logging.getLogger("eegexp.label_quality")

COORDS = {"2d": ["u", "v"], "3d": ["x", "y", "z"]}


def to_array(df: pd.DataFrame, frames: np.ndarray, names: list[str], cols: list[str]) -> np.ndarray:
    """(frames, N, k) array from a long table (frame, electrode, cols...); NaN where a row is missing."""
    out = np.full((len(frames), len(names), len(cols)), np.nan)
    fi = {f: i for i, f in enumerate(frames)}
    ei = {n: j for j, n in enumerate(names)}
    sub = df[df["frame"].isin(fi) & df["electrode"].isin(ei)]
    out[sub["frame"].map(fi).to_numpy(), sub["electrode"].map(ei).to_numpy()] = sub[cols].to_numpy(dtype=float)
    return out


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


def label_quality(cfg: DictConfig, progress: bool = True) -> Path:
    lc = cfg.labels
    out_dir = Path(cfg.out_dir)
    generated = pd.read_parquet(out_dir / "test.parquet") if (out_dir / "test.parquet").exists() else None
    if generated is None:
        raise ArtifactError(f"{out_dir / 'test.parquet'}: not found (run the labels stage on the test session)")
    names = list(cfg.cap.electrodes)
    refs = {"manual": read_csv(lc.manual, ["frame", "electrode", "u", "v", "x", "y", "z"])}
    truth = Path(lc.manual_capture_dir) / "truth" / "electrodes.csv"
    if truth.exists():  # simulator: how close the generated (and the manual) labels come to the truth
        refs["truth"] = read_csv(truth, ["frame", "electrode", "x", "y", "z", "u", "v"])
    table = quality_table(generated, refs, names)
    if "truth" in refs:
        man = quality_table(refs["manual"].assign(visible=True), {"truth": refs["truth"]}, names)
        man["reference"] = "truth (manual labels)"
        table = pd.concat([table, man], ignore_index=True)
    out = out_dir / "quality.csv"
    write_csv(out, table)
    for r in table.itertuples():
        log.info("%s vs %-22s MAE %.2f +- %.2f, rMAE %.0f +- %.0f e-3, aCC %.3f", r.target, r.reference, r.mae,
                 r.mae_std, 1e3 * r.rmae, 1e3 * r.rmae_std, r.acc)
    return out


@hydra.main(version_base="1.3", config_path=CONF_PATH, config_name="config")
def main(cfg: DictConfig) -> None:
    run_stage("label_quality", label_quality, cfg)


if __name__ == "__main__":
    main()
