# @package _global_
# The labels' floor of a subject's montage on the two phantoms no network of experiment=heads trains
# on: each session's generated labels fused as localize fuses a network's views (its frames registered
# to each other from their depth and colour, no robot pose), against the simulator's electrodes in the
# true head frame. The labels are experiment=refined's (every frame registered to a fused model of its
# phantom, the electrodes found in the views that face them, the depth camera's offset measured on the
# calibration boards taken out), from views that face the camera within 45 degrees (views.min_cos 0.7)
# in 80 frames a session, and the fiducials digitized in five of them. The calibration is the paper's
# size (50 frames: 40 solve, 10 held out), which measures the depth's offset to about 0.2 mm (14 frames:
# 0.35). No network is trained:
#   snakemake --cores 2 --config experiment=heads_floor [seed=S] -- results/heads_floor/localize/{small,large}/montage.json
defaults:
  - heads
experiment_name: heads_floor
labels:
  refine:
    method: colored
    model: fused
  fused:
    min_cos: 0.5
  electrodes: views
  pixel: project
  views:
    min_cos: 0.7
  fiducial_views: 5
  depth_offset: true
calibration:
  n_solve: 40
  n_eval: 10
capture:
  sessions:
    calib: {n_frames: 50}
    small: {n_frames: 80}
    large: {n_frames: 80}
localize:
  source: labels
  sessions: [small, large]
