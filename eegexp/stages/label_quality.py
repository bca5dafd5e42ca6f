"""Label quality (paper Table 1, "Gen. Labels" rows): the generated labels of the test frames
against the manual labels, and on the simulator against the truth.

``python -m eegexp.label_quality out_dir=results/tiny/labels``

Writes ``labels/quality.csv``: a row per (target, reference) with the paper's metrics. Pixel
labels compare in px, 3D labels in mm (K).
"""

from __future__ import annotations

import logging
from pathlib import Path

import hydra
import pandas as pd
from omegaconf import DictConfig

from ..artifacts import annotations
from ..artifacts import capture as cap
from ..artifacts.labels import read_labels, write_quality
from ..artifacts.layout import CaptureDir, LabelsDir
from ..quality import quality_table
from . import CONF_PATH, run_app, run_stage

log = logging.getLogger("eegexp.label_quality")


def label_quality(cfg: DictConfig, progress: bool = True) -> Path:
    lc = cfg.labels
    out_dir = LabelsDir(cfg.out_dir)
    names = list(cfg.eeg_cap.electrodes)
    generated = read_labels(out_dir.labels("test"), names)
    refs = {"manual": annotations.read_manual(lc.manual, names=names)}
    test = CaptureDir(lc.manual_capture_dir)
    if test.has_truth:  # simulator: how close the generated (and the manual) labels come to the truth
        refs["truth"] = cap.read_truth_electrodes(test, ["frame", "electrode", "x", "y", "z", "u", "v"])
    table = quality_table(generated, refs, names)
    if "truth" in refs:
        man = quality_table(refs["manual"].assign(visible=True), {"truth": refs["truth"]}, names)
        man["reference"] = "truth (manual labels)"
        table = pd.concat([table, man], ignore_index=True)
    write_quality(out_dir.quality, table)
    for r in table.itertuples():
        log.info("%s vs %-22s MAE %.2f +- %.2f, rMAE %.0f +- %.0f e-3, aCC %.3f", r.target, r.reference, r.mae,
                 r.mae_std, 1e3 * r.rmae, 1e3 * r.rmae_std, r.acc)
    return out_dir.quality


@hydra.main(version_base="1.3", config_path=CONF_PATH, config_name="config")
def app(cfg: DictConfig) -> None:
    run_stage("label_quality", label_quality, cfg)


def main() -> None:
    run_app("label_quality", app)


if __name__ == "__main__":
    main()
