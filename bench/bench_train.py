"""Training throughput: fp32 against bf16 autocast, and the full data path against the model's
pure step, in one run.

    python bench/bench_train.py [--steps 4] [--model densenet121] [--size 254 270] [--batch 10]
                                [--precisions fp32 bf16]

All time Adam steps of the same model on the same batch size at the paper's crop
(270 x 254, RGBD), one row per precision (``train.precision``: fp32, or bf16 autocast with
the loss in fp32, as the train stage does), interleaved so that drifts in machine load hit
all alike. "pipeline": batches read from memory-mapped dataset arrays and normalized as the
train stage does (eegexp.learn.data.planes + make_inputs). "pure": one in-memory tensor,
forward + backward + step only. Goals: the data path costs < 10 %; bf16 halves a
step on a CPU with bf16 units.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from common import RESULTS, report  # bench/common.py (the scripts run from bench/)

from eegexp.artifacts.dataset import read_dataset as load_dataset
from eegexp.artifacts.dataset import write_dataset
from eegexp.learn.data import planes as _arrays
from eegexp.learn.inputs import make_inputs
from eegexp.learn.models import make_model, precision_name, resolve_precision
from eegexp.learn.settings import ModelSettings


def fake_dataset(folder: Path, n: int, h: int, w: int) -> None:
    rng = np.random.default_rng(0)
    arrays = {
        "rgb": rng.integers(0, 255, (n, h, w, 3), dtype=np.uint8),
        "depth": rng.integers(600, 1400, (n, h, w)).astype(np.uint16),
        "targets_2d": rng.uniform(0, 200, (n, 8, 2)), "targets_3d": rng.uniform(-200, 1200, (n, 8, 3)),
        "visible": np.ones((n, 8), bool),
    }
    write_dataset(folder, arrays, {"session": "bench", "frames": list(range(n)), "electrodes": [str(i) for i in range(8)],
                                   "crop_box": {"u0": 0, "v0": 0, "width": w, "height": h}, "scale": 1.0,
                                   "input_size": [h, w], "units": {"targets_2d": "px", "targets_3d": "mm", "depth": "mm"}})


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=4)
    ap.add_argument("--model", default="densenet121")
    ap.add_argument("--size", type=int, nargs=2, default=[254, 270])
    ap.add_argument("--batch", type=int, default=10)
    ap.add_argument("--out", type=Path, default=RESULTS / "train.json")
    ap.add_argument("--precisions", nargs="+", default=["fp32", "bf16"], choices=["fp32", "bf16", "auto"])
    args = ap.parse_args()
    h, w = args.size
    device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    y = torch.zeros(args.batch, 24, device=device)
    mean, std = [0.485, 0.456, 0.406, 1000.0], [0.229, 0.224, 0.225, 200.0]
    runs = {}
    for p in args.precisions:  # one model and optimizer per precision, from the same weights
        torch.manual_seed(0)
        model = make_model(ModelSettings(name=args.model), 4, 24).to(device)
        runs[p] = (model, torch.optim.Adam(model.parameters(), lr=1e-5), resolve_precision(p, device))

    def step(p, x):
        model, opt, dtype = runs[p]
        with torch.autocast(device.type, dtype=dtype or torch.float32, enabled=dtype is not None):
            out = model(x)
        loss = torch.nn.functional.mse_loss(out.float(), y)
        opt.zero_grad()
        loss.backward()
        opt.step()
        if device.type == "cuda":
            torch.cuda.synchronize()

    with tempfile.TemporaryDirectory() as tmp:
        fake_dataset(Path(tmp), args.batch * (args.steps + 2), h, w)
        ds = load_dataset(tmp)
        x_mem = make_inputs(*_arrays(ds, np.arange(args.batch), "rgbd"), "rgbd", mean, std, device)
        for p in runs:
            step(p, x_mem)  # warm-up
        rng = np.random.default_rng(1)
        times = {p: {"pure": [], "pipeline": [], "data_only": []} for p in runs}
        for _ in range(args.steps):
            for p in runs:
                t = time.perf_counter()
                step(p, x_mem)
                times[p]["pure"].append(time.perf_counter() - t)
                t = time.perf_counter()
                idx = np.sort(rng.choice(len(ds["rgb"]), args.batch, replace=False))
                x = make_inputs(*_arrays(ds, idx, "rgbd"), "rgbd", mean, std, device)
                td = time.perf_counter() - t
                step(p, x)
                times[p]["pipeline"].append(time.perf_counter() - t)
                times[p]["data_only"].append(td)
    base = np.median(times[args.precisions[0]]["pure"])
    rows = []
    for p, (_, _, dtype) in runs.items():
        pure, pipe = np.median(times[p]["pure"]), np.median(times[p]["pipeline"])
        rows.append({
            "device": str(device), "model": args.model, "precision": precision_name(dtype), "input": f"4x{h}x{w}",
            "batch": args.batch, "steps": args.steps, "step_s": round(float(pure), 3),
            "pure_images_per_s": round(args.batch / pure, 2), "pipeline_images_per_s": round(args.batch / pipe, 2),
            f"speedup_vs_{args.precisions[0]}": round(float(base / pure), 2),
            "data_path_ms": round(1000 * np.median(times[p]["data_only"]), 2),
            "data_path_share": round(float(np.median(times[p]["data_only"]) / pipe), 4),
        })
    report(rows, args.out)


if __name__ == "__main__":
    main()
