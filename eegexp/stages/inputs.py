"""What several stage apps read alike: the inputs of the label transfer (the calibration, the reference
annotation and the session it was made on), read through the artifact readers and handed over as data;
and the runtime a trained network runs under (``predict.runtime``, ``localize.runtime``)."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from ..artifacts import capture as cap
from ..artifacts.annotations import read_reference
from ..artifacts.calibration import read_handeye
from ..artifacts.layout import RunDir
from ..artifacts.runs import read_metrics
from ..core.data import SessionFrames
from ..labels.transfer import Reference, prepare_reference


def transfer_inputs(handeye: str | Path, reference: str | Path, reference_capture_dir: str | Path, names: list[str],
                    workspace_center_R) -> tuple[np.ndarray, Reference, np.ndarray, SessionFrames]:
    """``T_R_K`` (the calibration, which must see the workspace), the reference annotation in the cap's
    order carried to its reference frame, that frame's flange pose, and the reference session."""
    T_R_K, _ = read_handeye(handeye)
    session = cap.session_frames(reference_capture_dir)
    ref, T_R_EF_ref = prepare_reference(T_R_K, read_reference(reference, names), session, str(reference),
                                        workspace_center_R, str(handeye))
    return T_R_K, ref, T_R_EF_ref, session


def network_runtime(requested: str, model, ck: dict, model_path: str | Path, key: str) -> tuple[str, str]:
    """The runtime a stage runs the network of ``model_path`` under, and why. ``auto``: the choice of
    :func:`eegexp.learn.inference.choose_runtime` from the run's evaluation where it was measured on this
    machine (``metrics.json`` beside the model, its ``machine``), else from the fp32 runtimes timed now.
    ``torch_bf16`` asked for on a CPU without bf16 units runs, with a warning saying how much slower."""
    from ..learn.inference import choose_runtime, machine, measure_exact
    from ..learn.models import cpu_has_bf16

    log = logging.getLogger(f"eegexp.{key.split('.')[0]}")
    metrics_path = RunDir(Path(model_path).parent).metrics
    rows, where = None, ""
    if metrics_path.exists():
        m = read_metrics(metrics_path)
        if m.get("runtimes") and m.get("machine") == machine():
            rows, where = m["runtimes"], f"as evaluate measured on this machine ({metrics_path})"
    if requested == "auto":
        if rows is None:
            rows, where = measure_exact(model, ck), "timed now: no evaluation of this run on this machine"
        runtime, why = choose_runtime(rows)
        log.info("%s=auto: %s (%s; %s)", key, runtime, why, where)
        return runtime, f"{why}; {where}"
    if requested == "torch_bf16" and not cpu_has_bf16():
        base = {r["runtime"]: r["latency_ms"] for r in rows or []}
        slower = f"{base['torch_bf16'] / base['torch']:.1f}x slower than fp32 here ({where})" \
            if {"torch", "torch_bf16"} <= base.keys() else "slower than fp32"
        log.warning("%s=torch_bf16: this CPU has no bf16 units, so bf16 is emulated: %s; %s=auto chooses for you",
                    key, slower, key)
    return requested, "asked for"
