# @package _global_
# experiment=heads with BioSemi's 32-electrode cap: no frame shows all of it, so each
# electrode is marked in the frame of its phantom's session that shows it best
# (labels.reference_mode=per_electrode), and the unseen phantoms' sessions have 80 frames as well,
# enough for a clear view of every electrode. The grid: DenseNet121 on RGB, RGBD and D, 3D targets.
defaults:
  - heads
  - override /eeg_cap: biosemi32
experiment_name: heads32
labels:
  reference_mode: per_electrode
capture:
  sessions:
    small: {n_frames: 80}
    large: {n_frames: 80}
grid:
  targets: [3d]
