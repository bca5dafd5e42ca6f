# @package _global_
# Beyond the phantom (the paper's Discussion): what a lab's subject costs the grid's networks, and how many
# hand-labelled frames win it back. The grid of experiment=learn (DenseNet121 RGBD, 2D and 3D, from random
# weights at half resolution) learns on the phantom; then the shifts of conf/domains/subject.yaml:
# - each alone (colors, light, wall, camera), 20 test frames each: what it costs the unadapted runs;
# - all together: a session of 120 frames whose manual labels (the simulated annotator's clicks) adapt
#   the runs from k = 5, 20, 50 of them, beside a new network on the same frames and a reference on
#   all 120 frames' generated labels; tested on another session of 20 frames.
# The report's adapt.md and figures/adapt.png. On two CPU cores about an hour (docs/results.md).
defaults:
  - learn
  - override /domains: subject
experiment_name: adapt
capture:
  sessions:
    colors_test: {n_frames: 20, target: head, orientation_limits_deg: [20.0, 20.0, 30.0], domains: [colors]}
    light_test: {n_frames: 20, target: head, orientation_limits_deg: [20.0, 20.0, 30.0], domains: [light]}
    wall_test: {n_frames: 20, target: head, orientation_limits_deg: [20.0, 20.0, 30.0], domains: [wall]}
    camera_test: {n_frames: 20, target: head, orientation_limits_deg: [20.0, 20.0, 30.0], domains: [camera]}
    subject: {n_frames: 120, target: head, orientation_limits_deg: [20.0, 20.0, 30.0],
              domains: [colors, light, wall, camera]}
    subject_test: {n_frames: 20, target: head, orientation_limits_deg: [20.0, 20.0, 30.0],
                   domains: [colors, light, wall, camera]}
dataset:
  splits:
    colors: {sessions: [colors_test]}
    light: {sessions: [light_test]}
    wall: {sessions: [wall_test]}
    camera: {sessions: [camera_test]}
    subject: {sessions: [subject_test]}
adapt:
  sessions: {subject: subject}
  runs: [densenet121-rgbd-2d, densenet121-rgbd-3d]
  ks: [5, 20, 50]
  modes: [adapted, scratch, reference]
