# @package _global_
# The paper's study with the best labels (issue 16): every frame registered to a fused model of the
# phantom (colored ICP), the electrodes from many views and snapped to their domes, pixel labels
# projected at sub-pixel precision. Everything else as experiment=paper.
defaults:
  - paper
experiment_name: refined
labels:
  refine:
    method: colored
    model: fused
  electrodes: views
  pixel: project
