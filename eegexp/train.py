"""``python -m eegexp.train``: the train stage's Hydra app (eegexp/stages/train.py)."""

from eegexp.stages.train import main

if __name__ == "__main__":
    main()
