# @package _global_
# experiment=heads at the paper's settings, for a GPU: the same six phantoms and splits,
# 750 training frames per trained phantom (3000 in all, the paper's), 150 test frames per seen
# phantom and 300 per unseen one, the full-resolution crop, both architectures, the paper's
# schedule (300 epochs, Adam 1e-5 from ImageNet weights: weights_dir=...). The paper's grid took
# its 12 trainings on a GTX 1080 Ti; bench/gpu_check.sh measures a GPU's time per epoch first.
defaults:
  - heads
  - override /train: paper
experiment_name: heads_gpu
capture:
  sessions:
    calib: {n_frames: 50}
    train: {n_frames: 750}
    test: {n_frames: 150}
    b: {n_frames: 750}
    b_test: {n_frames: 150}
    c: {n_frames: 750}
    c_test: {n_frames: 150}
    d: {n_frames: 750}
    d_test: {n_frames: 150}
    small: {n_frames: 300}
    large: {n_frames: 300}
calibration:
  n_solve: 40
  n_eval: 10
  select: qr24
dataset:
  margin_px: 20
  scale: 1.0
grid:
  archs: [densenet121, seresnext50]
train:                     # the paper's schedule (eegexp/learn/settings.py; heads' CPU values are replaced)
  epochs: 300
  batch_size: 10
  lr: 1.0e-5
  lr_step_epochs: 50
  val_fraction: 0.1
evaluate:
  latency_runs: 20
  runtimes: [torch, torch_bf16, onnxruntime]
