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
calibration:
  n_solve: 10
  n_eval: 4
