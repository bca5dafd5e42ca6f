# Label transfer (paper 2.2) and the simulated annotators.
reference_capture_dir: ${layout:capture,train}   # the session whose frame is annotated once
reference_frame: null        # null: the simulated annotator takes the first frame showing every electrode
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
