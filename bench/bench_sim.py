"""Benchmark the simulated rig at the paper's frame sizes (Kinect V2: 1920x1080 color, 512x424 depth).

    python bench/bench_sim.py [--frames 30] [--out results/bench/sim.json]

Reports frames per second for rendering a color+depth pair (ray casting, sensor models),
for render + both PNGs written one after the other, for the capture stage itself (PNG
writes overlap the next frame's render), and the time of one color-to-depth registration. Goal: >= 5 rendered pairs per second.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
from common import RESULTS, report  # bench/common.py (the scripts run from bench/)

from eegexp.artifacts.capture import write_image as write_png
from eegexp.capture.acquisition import capture_frames
from eegexp.capture.sim.rig import make_sim_rig
from eegexp.config.composition import compose
from eegexp.core.camera import register_color_to_depth
from eegexp.stages.capture import planned_poses


def bench_session(session: str, n: int, tmp: Path) -> dict:
    cfg = compose(["experiment=paper"])  # the paper's sessions: enough poses for any --frames
    t0 = time.perf_counter()
    rig = make_sim_rig(cfg, session)
    build = time.perf_counter() - t0
    plan = planned_poses(cfg, session)
    n = min(n, len(plan))
    rig.prepare(0)
    rig.robot.move_to(plan[0])
    rig.camera.grab()  # warm-up: pixel rays and the wall image are cached per camera
    render, write, reg = [], [], []
    for i in range(n):
        t = time.perf_counter()
        rig.prepare(i)
        rig.robot.move_to(plan[i])
        frame = rig.camera.grab()
        rig.truth()
        render.append(time.perf_counter() - t)
        t = time.perf_counter()
        write_png(tmp / "c.png", frame.color, cfg.capture.png_compression)
        write_png(tmp / "d.png", frame.depth, cfg.capture.png_compression)
        write.append(time.perf_counter() - t)
        t = time.perf_counter()
        register_color_to_depth(frame.color, frame.depth, rig.camera.model)
        reg.append(time.perf_counter() - t)
    r, w = np.median(render), np.median(write)
    # the capture stage itself: writes overlap the next frame's render
    t = time.perf_counter()
    capture_frames(rig, plan[:n], tmp / session, "bench", cfg.rig.limits, cfg.capture.png_compression, progress=False)
    pipelined = n / (time.perf_counter() - t)
    return {
        "session": session,
        "frames": n,
        "scene_build_s": round(build, 3),
        "render_pair_ms": round(1000 * r, 1),
        "render_fps": round(1 / r, 2),
        "png_write_ms": round(1000 * w, 1),
        "serial_capture_fps": round(1 / (r + w), 2),
        "capture_stage_fps": round(pipelined, 2),
        "registration_ms": round(1000 * np.median(reg), 1),
        "render_fps_vs_goal_5": round((1 / r) / 5.0, 2),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--out", type=Path, default=RESULTS / "sim.json")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        rows = [bench_session(s, args.frames, Path(tmp)) for s in ("train", "calib")]
    report(rows, args.out)


if __name__ == "__main__":
    main()
