"""Training throughput: the full data path against the model's pure step, in one run.

    python bench/bench_train.py [--steps 4] [--model densenet121] [--size 254 270] [--batch 10]

Both time Adam steps of the same model on the same batch size at the paper's crop
(270 x 254, RGBD). "pipeline": batches read from memory-mapped dataset arrays and
normalized as the train stage does (eegexp.learn.data.planes + make_inputs). "pure": one
in-memory tensor, forward + backward + step only. Goal (issue 5): the data path costs < 10 %.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from common import report  # bench/common.py (the scripts run from bench/)
from omegaconf import OmegaConf

from eegexp.artifacts.dataset import read_dataset as load_dataset
from eegexp.artifacts.layout import DATASET_ARRAYS as ARRAYS
from eegexp.learn.data import planes as _arrays
from eegexp.learn.inputs import make_inputs
from eegexp.learn.models import make_model


def fake_dataset(folder: Path, n: int, h: int, w: int) -> None:
    rng = np.random.default_rng(0)
    arrays = {
        "rgb": rng.integers(0, 255, (n, h, w, 3), dtype=np.uint8),
        "depth": rng.integers(600, 1400, (n, h, w)).astype(np.uint16),
        "targets_2d": rng.uniform(0, 200, (n, 8, 2)), "targets_3d": rng.uniform(-200, 1200, (n, 8, 3)),
        "visible": np.ones((n, 8), bool),
    }
    for k in ARRAYS:
        np.save(folder / f"{k}.npy", arrays[k])
    (folder / "meta.json").write_text(json.dumps({"frames": list(range(n)), "electrodes": [str(i) for i in range(8)],
                                                  "crop_box": {}, "input_size": [h, w]}))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=4)
    ap.add_argument("--model", default="densenet121")
    ap.add_argument("--size", type=int, nargs=2, default=[254, 270])
    ap.add_argument("--batch", type=int, default=10)
    ap.add_argument("--out", type=Path, default=Path("results/bench/train.json"))
    args = ap.parse_args()
    h, w = args.size
    device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    torch.manual_seed(0)
    model = make_model(OmegaConf.create({"name": args.model, "pretrained_file": None}), 4, 24).to(device)
    opt = torch.optim.Adam(model.parameters(), lr=1e-5)
    y = torch.zeros(args.batch, 24, device=device)
    mean, std = [0.485, 0.456, 0.406, 1000.0], [0.229, 0.224, 0.225, 200.0]

    def step(x):
        loss = torch.nn.functional.mse_loss(model(x), y)
        opt.zero_grad()
        loss.backward()
        opt.step()
        if device.type == "cuda":
            torch.cuda.synchronize()

    with tempfile.TemporaryDirectory() as tmp:
        fake_dataset(Path(tmp), args.batch * (args.steps + 2), h, w)
        ds = load_dataset(tmp)
        x_mem = make_inputs(*_arrays(ds, np.arange(args.batch), "rgbd"), "rgbd", mean, std, device)
        step(x_mem)  # warm-up
        rng = np.random.default_rng(1)
        times = {"pure": [], "pipeline": [], "data_only": []}
        for _ in range(args.steps):  # interleaved, so drifts in machine load hit both alike
            t = time.perf_counter()
            step(x_mem)
            times["pure"].append(time.perf_counter() - t)
            t = time.perf_counter()
            idx = np.sort(rng.choice(len(ds["rgb"]), args.batch, replace=False))
            x = make_inputs(*_arrays(ds, idx, "rgbd"), "rgbd", mean, std, device)
            td = time.perf_counter() - t
            step(x)
            times["pipeline"].append(time.perf_counter() - t)
            times["data_only"].append(td)
    pure, pipe = np.median(times["pure"]), np.median(times["pipeline"])
    res = {
        "device": str(device), "model": args.model, "input": f"4x{h}x{w}", "batch": args.batch, "steps": args.steps,
        "pure_images_per_s": round(args.batch / pure, 2), "pipeline_images_per_s": round(args.batch / pipe, 2),
        "data_path_ms": round(1000 * np.median(times["data_only"]), 2),
        "data_path_share": round(float(np.median(times["data_only"]) / pipe), 4),
    }
    report(res, args.out)


if __name__ == "__main__":
    main()
