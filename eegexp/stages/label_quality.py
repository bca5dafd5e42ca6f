"""Label quality (paper Table 1, "Gen. Labels" rows): the generated labels of the test frames
against the manual labels, and on the simulator against the truth.

``python -m eegexp label_quality out_dir=results/tiny/labels``

Writes ``labels/quality.csv``: a row per (method, target, reference) with the paper's metrics.
Pixel labels compare in px, 3D labels in mm (K). Where the labels go beyond the paper
(``labels.refine``, ``labels.electrodes``, ``labels.pixel``), every method is measured side by side
from the same inputs: ``paper`` (eq. (2), the click, the nearest point's pixel), ``refined``
(each frame's registered pose, the click), ``refined+views`` (and the electrodes from many views),
then ``+projected`` (the pixel label projected); ``used`` marks the labels the dataset takes. And
``labels/quality_vs_rotation.png``: each test frame's error against the flange's rotation from the
reference pose, the paper's labels beside the used ones.
"""

from __future__ import annotations

import logging
from pathlib import Path

import hydra
import numpy as np
import pandas as pd
from omegaconf import DictConfig

from ..artifacts import annotations
from ..artifacts import capture as cap
from ..artifacts.labels import read_labels, write_quality
from ..artifacts.layout import CaptureDir, LabelsDir
from ..artifacts.phantom import read_phantom, read_registration
from ..artifacts.report import write_figure
from ..calibration.depth import with_depth_offset
from ..config import target_names, uses_phantom
from ..labels.quality import frame_error_figure, quality_table
from ..labels.transfer import generate_labels
from . import CONF_PATH, run_app, run_stage
from .inputs import label_depth_offset, transfer_inputs

log = logging.getLogger("eegexp.label_quality")


def method_name(refine: str, electrodes: str, pixel: str) -> str:
    """The quality table's name of a way to make labels."""
    if refine == "none" and electrodes == "click" and pixel == "nearest":
        return "paper"
    parts = ["refined" if refine != "none" else "eq2"]
    parts += ["views"] if electrodes == "views" else []
    parts += ["projected"] if pixel == "project" else []
    return "+".join(parts)


def variants(lc) -> list[tuple[str, str, str]]:
    """(refine, electrodes, pixel) of every method to compare: the paper's, then one change at a time
    towards the configured one."""
    used = (str(lc.refine.method), str(lc.electrodes), str(lc.pixel))
    out = [("none", "click", "nearest")]
    steps = [("refine", used[0] != "none"), ("electrodes", used[1] == "views"), ("pixel", used[2] == "project")]
    cur = list(out[0])
    for k, (_what, on) in enumerate(steps):
        if on:
            cur[k] = used[k]
            out.append(tuple(cur))
    return out


def label_quality(cfg: DictConfig, progress: bool = True) -> Path:
    lc = cfg.labels
    out_dir = LabelsDir(cfg.out_dir)
    names = list(cfg.eeg_cap.electrodes)
    generated = read_labels(out_dir.labels("test"), target_names(cfg))
    generated = generated[generated["electrode"].isin(names)]  # the fiducials' labels: no manual or true ones
    refs = {"manual": annotations.read_manual(lc.manual, names=names)}
    test = CaptureDir(lc.manual_capture_dir)
    if test.has_truth:  # simulator: how close the generated (and the manual) labels come to the truth
        refs["truth"] = cap.read_truth_electrodes(test, ["frame", "electrode", "x", "y", "z", "u", "v"])
    used = method_name(str(lc.refine.method), str(lc.electrodes), str(lc.pixel))
    reg = read_registration(out_dir.registration("test"))
    methods = {used: generated}
    if uses_phantom(lc):
        methods = compare_methods(cfg, test, reg, names, progress)
        methods[used] = generated  # the labels as written, not recomputed
    tables = []
    for name, labels in methods.items():
        t = quality_table(labels, refs, names)
        t.insert(0, "method", name)
        t.insert(1, "used", name == used)
        tables.append(t)
    if "truth" in refs:
        man = quality_table(refs["manual"].assign(visible=True), {"truth": refs["truth"]}, names)
        man["reference"] = "truth (manual labels)"
        man.insert(0, "method", "manual")
        man.insert(1, "used", False)
        tables.append(man)
    table = pd.concat(tables, ignore_index=True)
    flagged = int((~reg["accepted"]).sum()) if (reg["method"] != "none").any() else 0
    table["frames_flagged"] = np.where(table["method"].str.startswith("refined"), flagged, 0)
    write_quality(out_dir.quality, table)
    write_figure(out_dir.quality_figure, frame_error_figure(methods, used, refs, reg, names), dpi=110)
    for r in table.itertuples():
        log.info("%-24s %s vs %-22s MAE %.2f +- %.2f, rMAE %.0f +- %.0f e-3, aCC %.3f", r.method, r.target, r.reference,
                 r.mae, r.mae_std, 1e3 * r.rmae, 1e3 * r.rmae_std, r.acc)
    if flagged:
        log.info("%d of %d test frames kept eq. (2)'s labels: %s", flagged, len(reg),
                 ", ".join(f"{k} {v}" for k, v in reg.loc[~reg["accepted"], "reason"].value_counts().items()))
    return out_dir.quality


def compare_methods(cfg: DictConfig, test: CaptureDir, reg: pd.DataFrame, names: list[str],
                    progress: bool) -> dict[str, pd.DataFrame]:
    """The test session's labels by each method of :func:`variants`, from the same inputs: the
    registration table's poses (the labels stage's registrations) and the phantom's electrodes."""
    lc = cfg.labels
    depth_offset = label_depth_offset(lc)
    T_R_K, reference, T_R_EF_ref, _ = transfer_inputs(lc.handeye, lc.reference, lc.reference_capture_dir, names,
                                                      cfg.capture.workspace.center, depth_offset)
    _, ph = read_phantom(lc.phantom, names)
    session = with_depth_offset(cap.session_frames(test), depth_offset)
    reg = reg.set_index("frame").loc[session.frames]
    T_M_K_used = cap.poses(reg.reset_index(), "")
    T_M_K_eq2 = np.linalg.inv(session.T_R_EF) @ T_R_K
    click = {"points_M": np.array([[e["click_x"], e["click_y"], e["click_z"]] for e in _ordered(ph, names)]),
             "normals_M": ph["normals"]}
    out = {}
    for refine, electrodes, pixel in variants(lc):
        name = method_name(refine, electrodes, pixel)
        if name == "paper":
            refined = None
        else:
            el = {"points_M": ph["points"], "normals_M": ph["normals"]} if electrodes == "views" else click
            refined = {"T_M_K": T_M_K_used if refine != "none" else T_M_K_eq2, **el}
        out[name] = generate_labels(session, T_R_K, reference, T_R_EF_ref, lc.visible_max_distance_mm,
                                    int(lc.search_radius_px), progress, refined=refined, pixel=pixel)
    return out


def _ordered(ph: dict, names: list[str]) -> list[dict]:
    by = {e["name"]: e for e in ph["electrodes"]}
    return [by[n] for n in names]


@hydra.main(version_base="1.3", config_path=CONF_PATH, config_name="config")
def app(cfg: DictConfig) -> None:
    run_stage("label_quality", label_quality, cfg)


def main() -> None:
    run_app("label_quality", app)


if __name__ == "__main__":
    main()
