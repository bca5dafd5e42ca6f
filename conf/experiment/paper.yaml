# @package _global_
# The paper's study: 50 calibration poses, 3000 train/val frames, 150 test frames, 8 electrodes.
defaults:
  - override /train: paper
experiment_name: paper
capture:
  sessions:
    calib: {n_frames: 50}
    train: {n_frames: 3000}
    test: {n_frames: 150}
calibration:
  n_solve: 40
  n_eval: 10
  select: qr24               # the paper's method
labels:
  fiducials: false           # the paper's networks learn the 8 electrodes alone (localize: the montage in K)
