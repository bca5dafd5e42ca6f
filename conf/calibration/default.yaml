# Hand-eye calibration (paper 2.1, 3): its settings and their defaults (40 pairs solve, 10 are held out,
# every method compared, the best kept) are declared in eegexp/calibration/settings.py; a file here, an
# experiment or the command line chooses other values (calibration.n_solve=...).
capture_dir: ${layout:capture,calib}
