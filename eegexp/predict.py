"""``python -m eegexp.predict``: the predict stage's Hydra app (eegexp/stages/predict.py)."""

from eegexp.stages.predict import main

if __name__ == "__main__":
    main()
