"""Evaluate stage (paper 2.3, Table 1): one trained run on the test session.

``python -m eegexp evaluate model=densenet121 modality=rgbd target=3d``

Predicts every test frame, and measures the predictions against the generated labels (all
electrodes, as the paper does; the fiducials a model learned beside them apart, in ``fiducials``),
against the manual labels (where an annotation exists) and, on the simulator, against its truth
(``capture/{session}/truth/``), with the paper's metrics (MAE, rMAE, aCC) plus per-electrode Euclidean
distances; times inference at batch 1 after a warm-up (median of ``evaluate.latency_runs``) on the device
used, and on the CPU as well. Writes ``predictions.parquet`` and ``metrics.json``.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import hydra
import numpy as np
import pandas as pd
import torch
from omegaconf import DictConfig

from ..artifacts import annotations, capture, runs
from ..artifacts.dataset import read_dataset, row_sessions
from ..artifacts.layout import RunDir
from ..core.camera import PinholeCamera
from ..core.data import COORDS, UNITS, electrode_index, to_array
from ..core.errors import ArtifactError
from ..core.metrics import regression_metrics
from ..learn.data import dataset_window, model_window
from ..learn.inference import ONNX_RUNTIMES, PAPER_INPUT, example_input, latency_ms, machine, make_runner, predict_arrays
from ..learn.models import model_from_checkpoint, resolve_device
from ..learn.onnx import onnx_bytes
from ..learn.settings import INT8_RUNTIMES
from . import CONF_PATH, run_app, run_stage
from .runtime import calibration_inputs

log = logging.getLogger("eegexp.evaluate")


def _clean(m: dict) -> dict:
    return {k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in m.items()}


def compare_runtimes(model, ck: dict, ds: dict, generated: np.ndarray, names: list[str], runtimes: list[str],
                     runs: int, calibration: np.ndarray | None = None, el: list[int] | None = None) -> list[dict]:
    """Each runtime on the CPU: its batch-1 latency at the paper's crop (:data:`PAPER_INPUT`) and its
    MAE on the test frames against the generated labels (``generated`` and ``names``: the outputs ``el``
    of the model's, the electrodes), beside PyTorch's (fp32); and what it costs once before the first frame
    (``setup_s``: the ONNX export where it runs one, an int8 runtime's calibration), which ``runtime: auto``
    weighs against the frames it will run."""
    cpu = torch.device("cpu")
    example = example_input(ck)
    rows, base, onnx = [], None, None
    export_s = 0.0
    for rt in runtimes:
        t0 = time.perf_counter()
        if rt in ONNX_RUNTIMES and onnx is None:
            onnx = onnx_bytes(model, example)  # exported once for every runtime that runs it
            export_s = time.perf_counter() - t0
        t1 = time.perf_counter()
        runner = make_runner(model, rt, cpu, example, calibration, onnx)
        setup_s = (export_s if rt in ONNX_RUNTIMES else 0.0) + time.perf_counter() - t1
        pred = predict_arrays(runner, ck, ds, cpu)
        mae = float(regression_metrics(pred if el is None else pred[:, el], generated, names)["mae"])
        ms = latency_ms(runner, ck, None, cpu, runs, PAPER_INPUT)
        rows.append({"runtime": rt, "device": "cpu", "input": f"{example.shape[1]}x{PAPER_INPUT[0]}x{PAPER_INPUT[1]}",
                     "latency_ms": ms, "mae": mae, "setup_s": round(setup_s, 3)})
        if rt == "torch":
            base = rows[-1]
    for r in rows:
        r["speedup_vs_torch"] = base["latency_ms"] / r["latency_ms"] if base else None
        r["mae_delta"] = r["mae"] - base["mae"] if base else None
    return rows


def evaluate(cfg: DictConfig, progress: bool = True) -> dict:
    ec = cfg.evaluate
    run = RunDir(cfg.out_dir)
    device = resolve_device(cfg.train.device)
    ck = runs.read_model(Path(ec.model) if ec.model else run.model)
    model = model_from_checkpoint(ck, device)
    ds = read_dataset(ec.dataset_dir)
    meta = ds["meta"]
    names, frames = meta["electrodes"], np.asarray(meta["frames"])
    sessions = row_sessions(meta)
    spanning = meta.get("sessions") is not None  # a split of several sessions
    if names != ck["electrodes"]:
        raise ArtifactError(f"{ec.dataset_dir}: electrodes {names} differ from the model's {ck['electrodes']}")
    window = dataset_window(meta)
    if ck.get("depth_camera") is not None and meta.get("depth_camera") is not None:
        want = model_window(ck, PinholeCamera.from_dict(meta["depth_camera"]), f"{ec.dataset_dir}").box
        if want != window.box:
            raise ArtifactError(f"{ec.dataset_dir}: cropped at {window.box}, but the model's window is {want} in "
                                "these frames (a dataset of another study's train split?)")
    pred = predict_arrays(model, ck, ds, device)
    target = ck["target"]
    generated = np.asarray(ds[f"targets_{target}"], dtype=float)
    el = electrode_index(names)  # Table 1's: the electrodes; the fiducials apart
    fid = [i for i in range(len(names)) if i not in el]
    enames = [names[i] for i in el]
    res = {"run": run.name, "arch": ck["arch"], "short": cfg.model.short, "modality": ck["modality"],
           "target": target, "unit": UNITS[target], "test_frames": int(len(frames)),
           "generated": _clean(regression_metrics(pred[:, el], generated[:, el], enames))}
    if fid:
        res["fiducials"] = _clean(regression_metrics(pred[:, fid], generated[:, fid], [names[i] for i in fid]))
    if ec.split != "test":
        res["split"] = str(ec.split)
    if spanning:
        res["sessions"] = sorted(set(sessions))
        rows = np.asarray(sessions)
        res["per_session"] = {s: {k: v for k, v in _clean(regression_metrics(pred[rows == s][:, el],
                                                                             generated[rows == s][:, el],
                                                                             enames)).items()
                                  if k in ("mae", "dist_mean", "n_values")} for s in res["sessions"]}
    pred_img = window.from_crop(pred) if target == "2d" else pred  # image pixels, like the manual labels
    cols = COORDS[target]
    manual_path = Path(ec.manual)
    if spanning or meta["session"] != "test":  # the manual labels are the test session's (the manual stage)
        log.info("%s: split %s is not the test session; no manual labels to compare", run.name, ec.split)
    elif manual_path.exists():
        manual = to_array(annotations.read_manual(manual_path, ["frame", "electrode", *cols], enames), frames, enames,
                          cols)
        res["manual"] = _clean(regression_metrics(pred_img[:, el], manual, enames))
    else:
        log.warning("%s: no manual labels; only the generated ones are compared", manual_path)
    truth = capture.truth_targets(ec.captures, sessions, frames, enames, cols)
    if truth is not None:  # the simulator's electrodes, in the network's units as the generated labels are
        res["truth"] = _clean(regression_metrics(pred[:, el], window.to_crop(truth) if target == "2d" else truth,
                                                 enames))
    res["latency_ms"] = {str(device): latency_ms(model, ck, ds, device, int(ec.latency_runs))}
    if device.type != "cpu":
        res["latency_ms"]["cpu"] = latency_ms(model.cpu(), ck, ds, torch.device("cpu"), int(ec.latency_runs))
    if ec.split == "test":  # the runtimes' latency and accuracy change, once per run
        calib = calibration_inputs(ck, ec.calibration_dataset_dir, int(ec.calibration_frames)) \
            if set(INT8_RUNTIMES) & set(ec.runtimes) else None
        res["runtimes"] = compare_runtimes(model.cpu(), ck, ds, generated[:, el], enames, list(ec.runtimes),
                                           int(ec.latency_runs), calib, el)
        res["machine"] = machine()  # where the runtimes were timed: runtime=auto trusts them on the same
    res["device"] = str(device)
    res["torch_threads"] = torch.get_num_threads()
    recs = pd.DataFrame({"frame": np.repeat(frames, len(names)), "electrode": np.tile(names, len(frames))})
    if spanning:
        recs.insert(0, "session", np.repeat(sessions, len(names)))
    for j, c in enumerate(cols):
        recs[c] = pred_img[..., j].ravel()
    runs.write_predictions(run.predictions_of(ec.split), recs)
    runs.write_metrics(run.metrics_of(ec.split), res)
    g, m, t = res["generated"], res.get("manual", {}), res.get("truth", {})
    log.info("%s on %s: vs generated MAE %.2f %s, vs manual MAE %s, vs the truth %s, %.1f ms/frame on %s", run.name,
             ec.split, g["mae"], res["unit"], f"{m['mae']:.2f}" if m.get("mae") is not None else "-",
             f"{t['mae']:.2f}" if t.get("mae") is not None else "-", res["latency_ms"][str(device)], device)
    return res


@hydra.main(version_base="1.3", config_path=CONF_PATH, config_name="config")
def app(cfg: DictConfig) -> None:
    run_stage("evaluate", evaluate, cfg)


def main() -> None:
    run_app("evaluate", app)


if __name__ == "__main__":
    main()
