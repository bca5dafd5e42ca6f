# @package _global_
# A small CPU experiment that shows the networks learn (README, "Training"): 200 train/val
# frames at half resolution, densenet121 from random weights, a dozen epochs.
defaults:
  - override /train: tiny
experiment_name: learn
capture:
  sessions:
    calib: {n_frames: 14}
    train: {n_frames: 200}
    test: {n_frames: 20}
calibration:
  n_solve: 10
  n_eval: 4
dataset:
  margin_px: 10
  scale: 0.5
grid:
  archs: [densenet121]
  modalities: [rgbd]
  targets: [2d, 3d]
train:
  epochs: 12
  batch_size: 8
  lr: 5.0e-4               # random init learns faster than the paper's 1e-5 (which assumes ImageNet weights)
  lr_step_epochs: 4
  val_fraction: 0.15
