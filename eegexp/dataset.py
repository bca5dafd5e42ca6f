"""``python -m eegexp.dataset``: the dataset stage's Hydra app (eegexp/stages/dataset.py)."""

from eegexp.stages.dataset import main

if __name__ == "__main__":
    main()
