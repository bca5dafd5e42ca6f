"""``python -m eegexp.labels``: the labels stage's Hydra app (eegexp/stages/labels.py)."""

from eegexp.stages.labels import main

if __name__ == "__main__":
    main()
