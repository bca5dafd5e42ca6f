# Label transfer (paper 2.2) and the simulated annotators.
reference_capture_dir: ${layout:capture,train}   # the session whose frame is annotated once
reference_frame: null        # null: the simulated annotator takes the first frame showing every electrode
reference_mode: one          # one: every electrode in one frame (the paper); per_electrode: each in the frame
                             # that shows it most face-on, eq. (1) with that frame's pose (a 32-electrode cap)
reference: ${layout:reference}
handeye: ${layout:handeye}
capture_dir: ${layout:capture,${session}}         # the session to label
manual_capture_dir: ${layout:capture,test}        # the session annotated by hand
manual: ${layout:manual}
depth_search_px: 3           # a click on a depth hole takes the depth within this many pixels
visible_max_distance_mm: 5.0 # visible: the nearest cloud point is this close (and the electrode faces the camera)
search_radius_px: 6          # first window of the nearest-point search (grown until provably exact)
annotation_noise_px: 1.0     # simulated reference clicks
manual_noise_px: 0.5         # simulated manual test labels
manual_min_cos: 0.5          # the simulated person marks electrodes seen within 60 deg of face-on
min_visible_fraction: 0.5     # below it the labels stage warns, naming the calibration (91 % on the simulator)

# Beyond the paper: labels better than the calibration allows. The paper's choices are
# the defaults (refine.method none, electrodes click, pixel nearest); experiment=refined takes the best.
phantom: ${layout:phantom}   # labels/phantom/: the phantom's model and its electrodes (eegexp.stages.phantom)
refine:                      # each frame's cloud registered to a model of the phantom, from eq. (2)
  method: none               # none: eq. (2) as in the paper; icp: point-to-plane ICP, Tukey kernel; colored: then colored ICP
  model: fused               # reference: the reference frame's cloud; fused: a TSDF of many training frames
  voxel_mm: 3.0              # the frame's cloud, voxel-averaged
  crop_margin_mm: 30.0       # the crop: a sphere this far beyond the farthest transferred electrode
  max_correspondence_mm: 8.0
  robust_k_mm: 2.0           # Tukey's k
  max_iterations: 30
  colored_max_correspondence_mm: 4.0
  lambda_geometric: 0.9      # colored ICP's weight of geometry against color
  min_points: 300            # fewer cropped points: flagged no_depth
  min_fitness: 0.6           # accepted only with: this share of the frame's points matched,
  min_coverage: 0.6          # ... this share of the model's camera-facing points matched (half out of view: flagged),
  max_rmse_mm: 3.0           # ... inlier RMSE at most this,
  max_correction_mm: 10.0    # ... and no electrode moved farther than this,
  max_correction_deg: 5.0    # ... nor turned more than this from eq. (2)
fused:                       # refine.model = fused
  frames: 60                 # training frames fused, evenly spaced
  voxel_mm: 1.5
  sdf_trunc_mm: 5.0
  rounds: 2                  # fuse, register the frames to the fusion, fuse again at the registered poses
  model_voxel_mm: 2.0
  min_cos: 0.0               # a pixel is fused only where its surface faces the camera this well (0: every pixel;
                             # experiment=refined takes 0.5)
electrodes: click            # click: the reference annotation; views: each electrode from many frames (eegexp.labels.views)
views:
  per_electrode: 25          # each electrode's most face-on training frames
  min_cos: 0.8
  search_mm: 9.0             # its blob: within this of the current estimate
  min_pixels: 4
  min_whiteness: 0.85        # min over max color channel (light grey electrodes on a blue cap)
  inlier_mm: 2.0
  min_views: 3
  rounds: 2
  snap: true                 # then to the dome's apex on the fused surface (refine.model = fused)
pixel: nearest               # nearest: the nearest cloud point's pixel (the paper); project: the 3D label projected, sub-pixel
workers: 2                   # processes registering frames side by side
