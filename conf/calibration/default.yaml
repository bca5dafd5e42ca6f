# Hand-eye calibration (paper 2.1, 3): 40 pairs solve, 10 evaluate.
capture_dir: ${layout:capture,calib}
checkerboard:
  inner_corners: [8, 5]      # one odd, one even: the board has a defined origin (no 180 deg ambiguity)
  square_mm: 40.0
n_solve: 40
n_eval: 10
max_reprojection_px: 1.0     # PnP RMS above this drops the frame
methods: [qr24, qr24_refine, shah, li]   # qr24_refine: QR24 then corner-reprojection refinement
select: best                 # the labels use this method's result: best (lowest held-out error) or a method
