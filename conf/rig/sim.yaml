# The built-in simulated rig: UR3-like robot + Kinect V2-like camera + fsaverage head phantom.
backend: sim
camera:
  preset: kinect_v2
  filter_occlusions: true
limits:                    # safety envelope: a plan leaving it is refused before any move
  workspace:
    center: [250.0, 0.0, 150.0]   # flange positions, robot base R, mm
    size: [520.0, 520.0, 320.0]
  orientation:
    nominal_rotvec: [0.0, 0.0, 0.0]   # flange z up
    limits_deg: [30.0, 30.0, 40.0]    # about the flange's x, y, z (intrinsic XYZ)
sim:
  frame_period_s: 1.0      # stop-and-go: move, settle, grab
  robot:
    repeatability_mm: 0.03   # UR3: +-0.1 mm
    repeatability_deg: 0.005
    settle_error_mm: 0.01
    # unmodelled kinematics (a UR's absolute accuracy is millimetres, far worse than its repeatability)
    scale_error: [0.006, -0.005, 0.004]   # position error per base axis, relative
    tilt_error_deg_per_m: 1.5             # tilt growing with distance from the workspace centre
    rotation_scale_error: 0.02            # orientation deviations from nominal come out 2 % larger
  camera:
    depth_noise_base_mm: 0.5
    depth_noise_mm_at_1m: 1.0  # axial noise grows with z^2
    depth_bias_mm: 1.0
    grazing_cos: 0.2
    dropout_fraction: 0.0005
    edge_threshold_mm: 25.0
    flying_pixel_fraction: 0.3
    min_range_mm: 500.0
    max_range_mm: 4500.0
    ambient: 0.35
    diffuse: 0.65
    color_noise: 2.0
    color_blur_px: 0.7
    # the factory calibration in camera.json is not exactly the true one
    extrinsic_error_mm: 0.5    # T_K_C
    extrinsic_error_deg: 0.1
    focal_error: 0.003         # true depth focal length = factory x (1 + this)
    principal_point_error_px: 1.0
  scene:
    camera_eye_R: [-646.27, 0.0, 902.06]  # 1.0 m from the head centre, 40 deg above horizontal
    camera_target_R: [119.77, 0.0, 259.27]  # the head centre at the nominal pose
    camera_up_R: [0.0, 0.0, 1.0]
    wall_distance_mm: 2200.0
    # head on a bracket: centre 170 mm out, the top of the head (between Cz and Pz) towards the camera
    T_EF_H: [-130.228, 0.0, 109.274, -0.7887559, -0.7887559, 1.4229533]
    T_EF_CB: [61.2816, 140.0, 201.4253, -1.8167669, 1.8167669, -0.6612882]  # board faces the camera at the nominal pose
    head_subdivisions: 2
    # the phantom's size and shape; the defaults keep fsaverage's own head, a large one:
    # its cranium is 169 mm wide and 210 mm long (above the Fpz-T7-T8-Oz plane). Adults span about
    # 135-165 mm in breadth and 165-205 mm in length (5th percentile of women to 95th of men, British
    # adults aged 19-65, in the online anthropometry tables of City University of Hong Kong:
    # personal.cityu.edu.hk/meachan/online anthropometry, chapter 2, items 26 and 27)
    head:
      length_mm: null        # front-back extent of the cranium; null: fsaverage's
      breadth_mm: null       # left-right extent; null: fsaverage's
      height_scale: null     # the vertical scale; null: the mean of the other two
      deformation_mm: 0.0    # smooth random bumps along the normal, at most this high
      deformation_width_mm: 40.0
      deformation_seed: 0
    skin_color: [226, 192, 166]
    cap_color: [46, 56, 112]
    electrode_color: [222, 222, 214]
    wall_color: [150, 148, 140]
