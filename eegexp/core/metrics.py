"""The paper's regression metrics (after Borchani et al.'s multi-output regression survey)
and the per-electrode distances EEG users ask for.

Arrays are (frames, N, k): N electrodes, k = 2 (pixels) or 3 (mm). NaN marks a missing
label (a manual annotation exists only for visible electrodes); such entries are left out.
"""

from __future__ import annotations

import numpy as np


def regression_metrics(pred: np.ndarray, target: np.ndarray, electrode_names: list[str] | None = None) -> dict:
    """MAE, rMAE, aCC and Euclidean distances of predictions against targets.

    - ``mae``, ``mae_std``: mean and standard deviation of ``|pred - target|`` over all
      frames, electrodes and coordinates;
    - ``rmae``, ``rmae_std``: for each output (electrode, coordinate), its MAE divided by the
      standard deviation of that output's targets; mean and standard deviation over outputs
      (the paper prints them x 1e-3);
    - ``acc``: the Pearson correlation of prediction and target for each output, averaged
      over the outputs (the average correlation coefficient);
    - ``dist_mean``, ``dist_p95``: mean and 95th percentile of the Euclidean distance per
      electrode and frame; ``per_electrode``: the mean distance of each electrode.
    """
    pred = np.asarray(pred, dtype=float)
    target = np.asarray(target, dtype=float)
    if pred.shape != target.shape or pred.ndim != 3:
        raise ValueError(f"pred and target must both be (frames, N, k), got {pred.shape} and {target.shape}")
    ok = np.isfinite(pred) & np.isfinite(target)
    err = np.abs(pred - target)
    abs_err = err[ok]
    n_out = pred.shape[1] * pred.shape[2]
    rmae, acc = [], []
    for j in range(pred.shape[1]):
        for c in range(pred.shape[2]):
            m = ok[:, j, c]
            if m.sum() < 2:
                continue
            t, p = target[m, j, c], pred[m, j, c]
            sd = np.std(t)
            if sd > 0:
                rmae.append(np.mean(np.abs(p - t)) / sd)
            if sd > 0 and np.std(p) > 0:
                acc.append(np.corrcoef(p, t)[0, 1])
    frame_ok = ok.all(axis=2)
    dist = np.linalg.norm(pred - target, axis=2)
    d = dist[frame_ok]
    per_el = [float(np.mean(dist[frame_ok[:, j], j])) if frame_ok[:, j].any() else float("nan")
              for j in range(pred.shape[1])]
    names = electrode_names or [str(j) for j in range(pred.shape[1])]
    nan = float("nan")
    return {
        "mae": float(abs_err.mean()) if abs_err.size else nan,
        "mae_std": float(abs_err.std()) if abs_err.size else nan,
        "rmae": float(np.mean(rmae)) if rmae else nan,
        "rmae_std": float(np.std(rmae)) if rmae else nan,
        "acc": float(np.mean(acc)) if acc else nan,
        "dist_mean": float(d.mean()) if d.size else nan,
        "dist_p95": float(np.percentile(d, 95)) if d.size else nan,
        "per_electrode": dict(zip(names, per_el)),
        "n_values": int(abs_err.size),
        "n_outputs": n_out,
    }
