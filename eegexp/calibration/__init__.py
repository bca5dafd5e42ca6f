"""Hand-eye calibration (paper 2.1): checkerboard poses (:mod:`.board`), QR24 (:mod:`.qr24`) and the
solvers to compare it with (:mod:`.methods`), a calibration session (:mod:`.session`), its settings
(:mod:`.settings`, which the config's schema imports without OpenCV)."""
