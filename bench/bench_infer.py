"""Batch-1 inference latency of the grid's networks under each runtime, in one run.

    python bench/bench_infer.py [--runs 20] [--models densenet121 seresnext50_32x4d]

4 input channels (RGBD) at the paper's crop (270 x 254), random weights (latency does not
depend on them), on this machine's CPU: ``torch`` (fp32), ``torch_bf16`` (bf16 autocast,
channels_last), ``onnxruntime`` (all graph optimizations), ``onnxruntime_int8`` (static
int8 quantization, the head in fp32, its ranges from 8 random inputs here; evaluate uses training
frames) and ``openvino`` (OpenVINO's CPU plugin, its default precision: bf16 with AMX), the runtimes of
``evaluate.runtimes`` / ``predict.runtime`` (eegexp/learn/inference.py). The runtimes take
turns in blocks of 5 runs, so drifts in machine load hit all alike; each row gives its median
and the speed-up over torch. The paper: 34 ms for DenseNet121 on a GTX 1080 Ti.
"""

from __future__ import annotations

import argparse
import time
import warnings
from pathlib import Path

import numpy as np
import torch
from common import RESULTS, report  # bench/common.py (the scripts run from bench/)

from eegexp.learn.inference import PAPER_INPUT, RUNTIMES, make_runner
from eegexp.learn.models import make_model
from eegexp.learn.settings import ModelSettings


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--models", nargs="+", default=["densenet121", "seresnext50_32x4d"])
    ap.add_argument("--out", type=Path, default=RESULTS / "infer.json")
    args = ap.parse_args()
    cpu = torch.device("cpu")
    x = torch.randn(1, 4, *PAPER_INPUT, generator=torch.Generator().manual_seed(0))
    rows = []
    for name in args.models:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # random weights; the legacy ONNX exporter
            model = make_model(ModelSettings(name=name), 4, 24).eval()
            calib = torch.randn(8, 4, *PAPER_INPUT, generator=torch.Generator().manual_seed(1)).numpy()
            runners = {rt: make_runner(model, rt, cpu, x, calib) for rt in RUNTIMES}
        times = {rt: [] for rt in runners}
        with torch.no_grad():
            for r in runners.values():
                for _ in range(3):
                    r(x)  # warm-up
            # rounds of short blocks: load drifts hit every runtime alike, and within a block no other
            # runtime's threads run (ONNX Runtime's workers spin for a while after a run)
            block = 5
            for _ in range(max(1, args.runs // block)):
                for rt, r in runners.items():
                    r(x)
                    for _ in range(block):
                        t = time.perf_counter()
                        r(x)
                        times[rt].append(time.perf_counter() - t)
        base = np.median(times["torch"])
        for rt in runners:
            ms = 1000 * float(np.median(times[rt]))
            rows.append({"model": name, "runtime": rt, "input": f"4x{PAPER_INPUT[0]}x{PAPER_INPUT[1]}", "runs": args.runs,
                         "threads": torch.get_num_threads(), "median_ms": round(ms, 1),
                         "speedup_vs_torch": round(float(base / np.median(times[rt])), 2)})
    report(rows, args.out)


if __name__ == "__main__":
    main()
