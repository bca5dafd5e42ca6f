"""``python -m eegexp.calibrate``: the calibrate stage's Hydra app (eegexp/stages/calibrate.py)."""

from eegexp.stages.calibrate import main

if __name__ == "__main__":
    main()
