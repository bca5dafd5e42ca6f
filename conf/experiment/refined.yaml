# @package _global_
# The paper's study with the best labels: every frame registered to a fused model of the
# phantom (colored ICP; fused from the pixels that face their camera), the electrodes from many views
# and snapped to their domes, pixel labels projected at sub-pixel precision, the depth camera's offset
# measured on the calibration boards taken out of the depth. Everything else as experiment=paper.
defaults:
  - paper
experiment_name: refined
labels:
  refine:
    method: colored
    model: fused
  fused:
    min_cos: 0.5     # fused only from the pixels that face their camera (the head's sides at grazing angles)
  electrodes: views
  pixel: project
  depth_offset: true
