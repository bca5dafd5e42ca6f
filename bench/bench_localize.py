"""A session's frames to a subject's montage, timed as ``eegexp localize`` does it: the network on every
frame, its electrodes matched to the domes each frame shows, the frames registered to each other, the
views fused, the head frame.

    python bench/bench_localize.py --session results/learn/capture/train \\
        --model results/learn/runs/densenet121-rgbd-3d/model.pt [--frames 100] [--runtime onnxruntime] \\
        [--dataset results/learn/dataset/train]

The first ``--frames`` frames of the session, the model's network under ``--runtime`` (its weights do not
change the inference's time; a model that has not learned makes a registration that fails early, so give
one that has: ``experiment=learn``'s). Times (1) ``eegexp.localize.predictions.network_points`` (the frames
read, the colour registered, cropped, batched), (2) with ``--dataset``, the fiducials' error measured on the
run's held-out training frames (``eegexp.stages.localize.held_out_offsets``) and (3)
``eegexp.localize.montage.localize``; the files' writing is not timed. The goal: 100 frames to a montage in 30 s on 2 cores.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time
from pathlib import Path

import torch
from common import RESULTS, report  # bench/common.py (the scripts run from bench/)

from eegexp.artifacts import capture as cap
from eegexp.artifacts import runs
from eegexp.core.data import FIDUCIALS
from eegexp.learn.data import model_window
from eegexp.learn.inference import example_input, make_runner
from eegexp.learn.models import model_from_checkpoint
from eegexp.localize.montage import localize
from eegexp.localize.predictions import network_points
from eegexp.localize.settings import LocalizeSettings
from eegexp.stages.localize import blob_finder, held_out_offsets


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--session", type=Path, required=True)
    ap.add_argument("--model", type=Path, required=True)
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--runtime", default="onnxruntime")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--dataset", type=Path, help="the run's training dataset: its held-out frames correct a 3D "
                    "network's fiducials, as eegexp localize does (default: none)")
    ap.add_argument("--snap-reads-again", action="store_true", help="the snap decodes each frame's images again, "
                    "as before it took the light blobs found while the prediction had them")
    ap.add_argument("--out", type=Path, default=RESULTS / "localize.json")
    a = ap.parse_args()
    session = cap.session_frames(a.session)
    keep = slice(0, min(a.frames, len(session.frames)))
    session = dataclasses.replace(session, frames=session.frames[keep], poses=session.poses[keep])
    ck = runs.read_model(a.model)
    names = list(ck["electrodes"])
    cpu = torch.device("cpu")
    runner = make_runner(model_from_checkpoint(ck, cpu), a.runtime, cpu, example_input(ck))
    t0 = time.perf_counter()
    window = model_window(ck, session.camera.depth, str(a.session))
    s = LocalizeSettings()
    finder = None if a.snap_reads_again else blob_finder(names, session, s)
    points, pixels, blobs = network_points(runner, ck, session, window, 3, progress=False, per_frame=finder)
    t1 = time.perf_counter()
    fid_px = pixels[:, [names.index(n) for n in FIDUCIALS]] if ck["target"] == "2d" and set(FIDUCIALS) <= set(names) \
        else None
    offsets = held_out_offsets(ck, runner, str(a.dataset), "bench") if a.dataset else None
    t_off = time.perf_counter()
    m = localize(session, points, names, s, workers=a.workers, progress=False, snap=True,
                 fiducial_pixels=fid_px, fiducial_offsets=offsets, blobs=blobs)
    t2 = time.perf_counter()
    report({"frames": len(session.frames), "model": f"{ck['arch']}-{ck['modality']}-{ck['target']}",
            "runtime": a.runtime, "input": "x".join(map(str, ck["input_size"])), "predict_s": round(t1 - t0, 2),
            "fiducial_offsets_s": round(t_off - t1, 2), "register_fuse_s": round(t2 - t_off, 2), "total_s": round(t2 - t0, 2),
            "registered": int(m.poses.accepted.sum()), "frame": m.frame,
            "snap": "reads the images again" if a.snap_reads_again else "blobs found in the prediction", "cores": os.cpu_count(),
            "torch_threads": torch.get_num_threads()}, a.out)


if __name__ == "__main__":
    main()
