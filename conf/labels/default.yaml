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
fiducials: true              # the reference annotation's NAS, LPA, RPA labelled in every frame (pixel: projected) and
                             # learned beside the electrodes, which alone Table 1 counts; the head frame of localize
fiducial_views: null         # the simulated digitizer takes the fiducials in this many frames in all, spread over the
                             # session (null: the reference frame's alone); the phantom stage carries each by its
                             # frame's registration and takes the median: the refined labels' fiducials
digitizer_noise_mm: null     # the simulated digitizer's error, per axis (null: none, the truth itself)
depth_offset: false          # take the depth camera's offset, measured on the calibration boards (handeye.json's
                             # depth), out of every depth image the label stages read (the paper: the depth as captured)

# Beyond the paper: labels better than the calibration allows. The paper's choices are
# the defaults (refine.method none, electrodes click, pixel nearest); experiment=refined takes the best.
phantom: ${layout:phantom}   # labels/phantom/: the phantom's model and its electrodes (eegexp.stages.phantom)
# refine (each frame's cloud registered to a model of the phantom, from eq. (2)), fused (the model as a
# TSDF of many training frames) and views (each electrode found again in many frames, electrodes: views):
# their keys, defaults (the paper's: no registration) and meanings are declared once, in
# eegexp/labels/settings.py
electrodes: click            # click: the reference annotation; views: each electrode from many frames (eegexp.labels.views)
pixel: nearest               # nearest: the nearest cloud point's pixel (the paper); project: the 3D label projected, sub-pixel
workers: 2                   # processes registering frames side by side
