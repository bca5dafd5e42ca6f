# Pose planning and recording. Positions are uniform in the workspace box (R, mm);
# orientations deviate from the rig's nominal flange orientation by up to the session's limits.
workspace:
  center: [250.0, 0.0, 150.0]
  size: [500.0, 500.0, 300.0]   # the paper's 500 x 500 x 300 mm
sessions:
  calib:
    n_frames: 50
    target: checkerboard
    orientation_limits_deg: [25.0, 25.0, 35.0]   # rotation diversity for hand-eye calibration
  train:
    n_frames: 3000
    target: head
    orientation_limits_deg: [20.0, 20.0, 30.0]
    start_at_home: true    # frame 0 at the workspace centre, nominal orientation: the frame to annotate
  test:
    n_frames: 150
    target: head
    orientation_limits_deg: [20.0, 20.0, 30.0]
mode: stop_and_go          # stop_and_go: move, settle, grab; continuous: frames stream while the robot moves
continuous:
  max_pose_gap_s: 0.02     # a frame farther than this from any logged pose is dropped (and counted)
  frame_period_s: 0.1      # at most one frame this often
order: sampled             # short_path: reorder the sampled poses for short robot moves (real rigs: faster, safer)
dry_run: false             # true: print the checked plan, connect to nothing, move nothing
png_compression: 1         # 0-9; 1 is fast and still lossless
plan_file: null            # optional CSV of poses (x,y,z,rx,ry,rz; mm, rad) to use instead of sampling
