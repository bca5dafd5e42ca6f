# Hand-eye calibration (paper 2.1, 3): 40 pairs solve, 10 evaluate.
checkerboard:
  inner_corners: [7, 5]
  square_mm: 40.0
n_solve: 40
n_eval: 10
max_reprojection_px: 1.0
refine: true
methods: [qr24, shah, li]
