"""``python -m eegexp.evaluate``: the evaluate stage's Hydra app (eegexp/stages/evaluate.py)."""

from eegexp.stages.evaluate import main

if __name__ == "__main__":
    main()
