# @package _global_
# The paper's future work: do RGB, D or RGBD generalize to a head of a size the networks
# never saw? Six phantoms on one shared calibration, each its own capture session: four are trained
# on (their held-out sessions are the "test" split, seen phantoms), two are only tested on (the
# "unseen" split: the smallest and the largest head, outside the trained sizes). Each phantom has its
# own reference annotation (a phantom swapped on the flange sits differently). The cap is the paper's
# 8 electrodes. BioSemi's 32 (eeg_cap=biosemi32 labels.reference_mode=per_electrode) needs more frames
# in each annotated session: in 24 the simulated annotator found no clear view of F7; in 80 it marks
# every phantom's 32, in 13-16 frames each (experiment=heads32).
#
# The `learn` scale: a CPU finishes it in about an hour (DenseNet121 from random weights, half
# resolution, 16 epochs). experiment=heads_gpu is the same study at the paper's settings, for a GPU.
defaults:
  - override /train: tiny
experiment_name: heads
rig:
  sim:
    # head sizes within the adult range of conf/rig/sim.yaml (length x breadth of the cranium, mm),
    # each with its own smooth deformation and its own cap and skin colours
    phantoms:
      a: {head: {length_mm: 185.0, breadth_mm: 150.0, deformation_mm: 3.0, deformation_seed: 1}}
      b: {head: {length_mm: 172.0, breadth_mm: 142.0, deformation_mm: 3.0, deformation_seed: 2},
          cap_color: [32, 32, 36], skin_color: [196, 150, 120]}
      c: {head: {length_mm: 198.0, breadth_mm: 160.0, deformation_mm: 3.0, deformation_seed: 3},
          cap_color: [70, 84, 104], skin_color: [238, 206, 184]}
      d: {head: {length_mm: 194.0, breadth_mm: 141.0, deformation_mm: 3.0, deformation_seed: 4},
          cap_color: [112, 40, 44]}
      small: {head: {length_mm: 165.0, breadth_mm: 135.0, deformation_mm: 3.0, deformation_seed: 5},
              cap_color: [40, 88, 60], skin_color: [150, 110, 86]}
      large: {head: {length_mm: 205.0, breadth_mm: 165.0, deformation_mm: 3.0, deformation_seed: 6},
              cap_color: [58, 62, 120], skin_color: [220, 184, 160]}
capture:
  sessions:
    calib: {n_frames: 14}
    train: {n_frames: 80, phantom: a}
    test: {n_frames: 20, phantom: a}                      # labelled by train's annotation (the paper)
    b: {n_frames: 80, target: head, orientation_limits_deg: [20.0, 20.0, 30.0], start_at_home: true,
        phantom: b, reference_session: b}
    b_test: {n_frames: 20, target: head, orientation_limits_deg: [20.0, 20.0, 30.0], phantom: b,
             reference_session: b}
    c: {n_frames: 80, target: head, orientation_limits_deg: [20.0, 20.0, 30.0], start_at_home: true,
        phantom: c, reference_session: c}
    c_test: {n_frames: 20, target: head, orientation_limits_deg: [20.0, 20.0, 30.0], phantom: c,
             reference_session: c}
    d: {n_frames: 80, target: head, orientation_limits_deg: [20.0, 20.0, 30.0], start_at_home: true,
        phantom: d, reference_session: d}
    d_test: {n_frames: 20, target: head, orientation_limits_deg: [20.0, 20.0, 30.0], phantom: d,
             reference_session: d}
    small: {n_frames: 40, target: head, orientation_limits_deg: [20.0, 20.0, 30.0], start_at_home: true,
            phantom: small, reference_session: small}
    large: {n_frames: 40, target: head, orientation_limits_deg: [20.0, 20.0, 30.0], start_at_home: true,
            phantom: large, reference_session: large}
calibration:
  n_solve: 10
  n_eval: 4
dataset:
  margin_px: 10
  scale: 0.5
  splits:
    train: {sessions: [train, b, c, d]}
    test: {sessions: [test, b_test, c_test, d_test]}   # seen phantoms, other poses
    unseen: {sessions: [small, large], unseen: true}
grid:
  archs: [densenet121]
  modalities: [rgb, rgbd, d]
  targets: [2d, 3d]
train:
  epochs: 16
  batch_size: 8
  lr: 5.0e-4               # random init learns faster than the paper's 1e-5 (which assumes ImageNet weights)
  lr_step_epochs: 5
  val_fraction: 0.15
evaluate:
  latency_runs: 5
  runtimes: [torch]        # the runtimes are compared elsewhere; here the splits are the question
localize:
  sessions: [test, small, large]   # the montages of a seen phantom and of the two unseen ones
