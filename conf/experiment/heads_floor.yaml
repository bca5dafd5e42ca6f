# @package _global_
# The labels' floor of a subject's montage on the two phantoms no network of experiment=heads trains
# on: each session's generated labels fused as localize fuses a network's views (its frames registered
# to each other from their depth and colour, no robot pose), against the simulator's electrodes in the
# true head frame. The labels are experiment=refined's (every frame registered to a fused model of its
# phantom, the electrodes found in the views that face them), taken from views that face the camera
# within 45 degrees (views.min_cos 0.7) in 80 frames a session, and the fiducials digitized in five of
# them. No network is trained:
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
capture:
  sessions:
    small: {n_frames: 80}
    large: {n_frames: 80}
localize:
  source: labels
  sessions: [small, large]
