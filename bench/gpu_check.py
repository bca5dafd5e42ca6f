"""One GPU check of the training loop and the grid's cost, for a bare GPU machine.

    bash bench/gpu_check.sh WHEELS_DIR [--out gpu_check.csv]   # on the GPU machine
    bash bench/gpu_check.sh --dry                               # here: everything but CUDA, tiny

Needs torch, timm and numpy only (plus eegexp.learn.models from this checkout). A dataset of
random frames at the paper's crop (270 x 254; uint8 color, 16-bit depth values, 48 frames)
is made in memory (23 MiB) and normalized on the device each step as the train stage does. For
DenseNet121 and SE-ResNeXt50 at batch 10 with AMP bf16 and channels_last, with and without
``torch.compile``: training images/s, seconds per epoch at 3000 frames, the paper's grid
projected (each architecture 6 runs of 300 epochs), batch-1 latency. Then N training
processes sharing the GPU (N = 1, 2, 3, 4): images/s per run and in all, and the largest N
that still adds throughput. Every training job asks Snakemake for ``gpu=1``, so on one GPU
``snakemake --resources gpu=N`` runs N trainings on it at once (docs/cluster.md). One CSV row per
measurement.
"""

from __future__ import annotations

import argparse
import csv
import multiprocessing as mp
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout's eegexp

PAPER = {"frames": 3000, "epochs": 300, "runs_per_arch": 6, "crop": (254, 270), "batch": 10}
MODELS = {"densenet121": "densenet121", "seresnext50": "seresnext50_32x4d"}
DRY_MODELS = {"resnet10t": "resnet10t"}  # --dry --models resnet10t: every step of the check in seconds (the test)
ALL_MODELS = {**MODELS, **DRY_MODELS}


def network(arch: str) -> torch.nn.Module:
    """The network ``arch`` as the train stage makes it (4 input channels, RGBD; 24 outputs). Its imports
    (timm, eegexp) come here, after the check for a CUDA device: a machine without one is told so at once."""
    from eegexp.learn.models import make_model
    from eegexp.learn.settings import ModelSettings

    return make_model(ModelSettings(name=ALL_MODELS[arch]), 4, 24)


def dataset(n: int, h: int, w: int):
    rng = np.random.default_rng(0)
    rgb = torch.from_numpy(rng.integers(0, 255, (n, h, w, 3), dtype=np.uint8))
    depth = torch.from_numpy(rng.integers(600, 1400, (n, h, w)).astype(np.int32))  # uint16 values
    return rgb, depth


def inputs(rgb, depth, idx, device, channels_last: bool):
    """What the train stage's make_inputs does, on the device: color /255 and ImageNet-normalized,
    depth standardized, concatenated to RGBD."""
    c = rgb[idx].to(device, non_blocking=True).permute(0, 3, 1, 2).float().div_(255)
    mean = torch.tensor([0.485, 0.456, 0.406], device=device).view(1, 3, 1, 1)
    std = torch.tensor([0.229, 0.224, 0.225], device=device).view(1, 3, 1, 1)
    d = depth[idx].to(device, non_blocking=True).float().sub_(1000).div_(200).unsqueeze(1)
    x = torch.cat([(c - mean) / std, d], 1)
    return x.contiguous(memory_format=torch.channels_last) if channels_last else x


def sync(device):
    if device.type == "cuda":
        torch.cuda.synchronize()


def train_rate(arch: str, device, size, batch: int, steps: int, compiled: bool, dry: bool) -> float:
    """Training images/s: Adam steps with bf16 autocast (loss in fp32) and channels_last."""
    torch.manual_seed(0)
    model = network(arch).to(device)
    model = model.to(memory_format=torch.channels_last)
    opt = torch.optim.Adam(model.parameters(), lr=1e-5)
    fwd = torch.compile(model, backend="eager" if dry else "inductor") if compiled else model
    rgb, depth = dataset(max(4 * batch, 48 if not dry else 2 * batch), *size)
    y = torch.zeros(batch, 24, device=device)
    g = torch.Generator().manual_seed(1)

    def step():
        idx = torch.randint(0, len(rgb), (batch,), generator=g)
        x = inputs(rgb, depth, idx, device, True)
        with torch.autocast(device.type, dtype=torch.bfloat16):
            out = fwd(x)
        loss = torch.nn.functional.mse_loss(out.float(), y)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    for _ in range(3 if not dry else 1):  # warm-up (compilation with torch.compile)
        step()
    sync(device)
    t = time.perf_counter()
    for _ in range(steps):
        step()
    sync(device)
    return batch * steps / (time.perf_counter() - t)


@torch.no_grad()
def latency_ms(arch: str, device, size, runs: int) -> float:
    model = network(arch).to(device).eval()
    model = model.to(memory_format=torch.channels_last)
    x = torch.randn(1, 4, *size, device=device).contiguous(memory_format=torch.channels_last)
    times = []
    for i in range(runs + 3):
        sync(device)
        t = time.perf_counter()
        with torch.autocast(device.type, dtype=torch.bfloat16):
            model(x)
        sync(device)
        if i >= 3:
            times.append(time.perf_counter() - t)
    return 1000 * float(np.median(times))


def _worker(arch, device, size, batch, steps, dry, start, q):
    warnings.filterwarnings("ignore", message=".*random weights")
    start.wait()
    q.put(train_rate(arch, torch.device(device), size, batch, steps, False, dry))


def shared_rates(arch: str, device, size, batch: int, steps: int, n: int, dry: bool) -> list[float]:
    """Images/s of each of ``n`` training processes started together on the same device."""
    ctx = mp.get_context("spawn")
    q, start = ctx.Queue(), ctx.Event()
    procs = [ctx.Process(target=_worker, args=(arch, str(device), size, batch, steps, dry, start, q)) for _ in range(n)]
    for p in procs:
        p.start()
    start.set()
    rates = [q.get(timeout=1800) for _ in procs]
    for p in procs:
        p.join()
        if p.exitcode:
            raise SystemExit(f"gpu_check: a training process of {arch} failed (exit {p.exitcode})")
    return rates


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dry", action="store_true", help="CPU, tiny inputs, a step or two: everything but CUDA")
    ap.add_argument("--out", type=Path, default=Path("gpu_check.csv"))
    ap.add_argument("--steps", type=int, default=None)
    ap.add_argument("--share", type=int, nargs="+", default=None, help="processes sharing the device (default 1 2 3 4)")
    ap.add_argument("--models", nargs="+", default=list(MODELS), choices=list(ALL_MODELS))
    a = ap.parse_args()
    if not a.dry and set(a.models) - set(MODELS):
        raise SystemExit(f"gpu_check: {', '.join(DRY_MODELS)} is for --dry only")
    if a.dry:
        device, size, steps, share = torch.device("cpu"), (32, 34), a.steps or 1, a.share or [2]
    else:
        if not torch.cuda.is_available():
            raise SystemExit("gpu_check: no CUDA device here (run with --dry to check the script without one)")
        device, size, steps, share = torch.device("cuda"), PAPER["crop"], a.steps or 20, a.share or [1, 2, 3, 4]
        torch.backends.cudnn.benchmark = True
    name = torch.cuda.get_device_name(0) if device.type == "cuda" else "cpu (dry run)"
    batch = PAPER["batch"] if not a.dry else 2
    rows, grid_s = [], 0.0
    stamp = {"device": name, "torch": torch.__version__, "input": f"4x{size[0]}x{size[1]}", "batch": batch}
    for arch in a.models:
        for compiled in (False, True):
            ips = train_rate(arch, device, size, batch, steps, compiled, a.dry)
            epoch_s = PAPER["frames"] / ips
            rows.append({**stamp, "arch": arch, "measure": "train", "compile": compiled, "processes": 1,
                         "images_per_s": round(ips, 2), "epoch_s_3000_frames": round(epoch_s, 1),
                         "paper_runs_h": round(PAPER["runs_per_arch"] * PAPER["epochs"] * epoch_s / 3600, 2)})
            print(rows[-1], flush=True)
        grid_s += PAPER["runs_per_arch"] * PAPER["epochs"] * PAPER["frames"] / max(
            r["images_per_s"] for r in rows if r["arch"] == arch and r["measure"] == "train")
        rows.append({**stamp, "arch": arch, "measure": "latency_ms_batch1_bf16", "compile": False, "processes": 1,
                     "images_per_s": None, "latency_ms": round(latency_ms(arch, device, size, 5 if a.dry else 50), 2)})
        print(rows[-1], flush=True)
    best = {}
    for arch in a.models:
        totals = {}
        for n in share:
            rates = shared_rates(arch, device, size, batch, steps, n, a.dry)
            totals[n] = sum(rates)
            rows.append({**stamp, "arch": arch, "measure": "shared", "compile": False, "processes": n,
                         "images_per_s": round(float(np.mean(rates)), 2), "total_images_per_s": round(totals[n], 2)})
            print(rows[-1], flush=True)
        # the most processes that still add at least 10 % to the total throughput
        n_best = share[0]
        for prev, n in zip(share, share[1:]):
            if totals[n] >= 1.1 * totals[prev] and n_best == prev:
                n_best = n
        best[arch] = n_best
    rows.append({**stamp, "arch": "grid", "measure": "paper_grid_projected_h", "compile": None, "processes": 1,
                 "images_per_s": None, "paper_grid_h": round(grid_s / 3600, 1),
                 "runs_per_gpu": min(best.values())})
    keys = sorted({k for r in rows for k in r}, key=lambda k: list(rows[0]).index(k) if k in rows[0] else 100)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    with open(a.out, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
    n = min(best.values())
    print(f"gpu_check: {len(rows)} rows -> {a.out}; the paper's grid projected at "
          f"{grid_s / 3600:.1f} GPU hours, {n} training run(s) per GPU: on this GPU, "
          f"snakemake --cores all --resources gpu={n} --config experiment=paper", flush=True)


if __name__ == "__main__":
    warnings.filterwarnings("ignore", message=".*random weights")  # latency and speed do not depend on them
    main()
