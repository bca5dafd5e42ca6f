"""``python -m eegexp.label_quality``: the label_quality stage's Hydra app (eegexp/stages/label_quality.py)."""

from eegexp.stages.label_quality import main

if __name__ == "__main__":
    main()
