# @package _global_
# Small enough for CI and a laptop: a few frames per session, a couple of training epochs.
defaults:
  - override /train: tiny
experiment_name: tiny
capture:
  sessions:
    calib: {n_frames: 14}
    train: {n_frames: 24}
    test: {n_frames: 8}
grid:
  threads: 1               # two of the grid's small jobs side by side on 2 cores (docs/benchmarks.md)
calibration:
  n_solve: 10
  n_eval: 4
dataset:
  margin_px: 10
  scale: 0.5               # half-resolution inputs: CPU training steps stay well under a second
evaluate:
  latency_runs: 5          # a pipeline check: the latency table's medians from 5 runs, not 20
  runtimes: [torch, onnxruntime]  # the bf16, int8 and OpenVINO runs cost 15 s an evaluation here (the
  #                                 other experiments compare all five)
  calibration_frames: 8
localize:
  sessions: [train]        # its 24 frames: 8 test frames show a lateral electrode too rarely to fuse
  source: labels           # the tiny grid's networks have not learned enough to find the head: the montage
  #                          from the generated labels (experiment=learn: the network's)
