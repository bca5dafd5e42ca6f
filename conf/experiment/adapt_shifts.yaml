# @package _global_
# experiment=adapt, and each shift adapted on its own as well: a pool session of 120 frames per shift (its
# manual labels), each adapting both runs at k = 20 (the goals' k) beside scratch at 20 and the reference on
# the pool's generated labels, tested on that shift's 20 frames. The all-shifts session keeps its learning
# curve at k = 5, 20, 50 only in experiment=adapt: adapt.ks is one list for every session. Five sessions
# adapted where experiment=adapt has one: 30 trainings in place of 14 (docs/workflow.md "Adaptation").
defaults:
  - adapt
experiment_name: adapt_shifts
capture:
  sessions:
    colors_pool: {n_frames: 120, target: head, orientation_limits_deg: [20.0, 20.0, 30.0], domains: [colors]}
    light_pool: {n_frames: 120, target: head, orientation_limits_deg: [20.0, 20.0, 30.0], domains: [light]}
    wall_pool: {n_frames: 120, target: head, orientation_limits_deg: [20.0, 20.0, 30.0], domains: [wall]}
    camera_pool: {n_frames: 120, target: head, orientation_limits_deg: [20.0, 20.0, 30.0], domains: [camera]}
adapt:
  sessions: {subject: subject, colors_pool: colors, light_pool: light, wall_pool: wall, camera_pool: camera}
  ks: [20]
