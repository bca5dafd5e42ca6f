"""``python -m eegexp.annotate``: the annotate stage's Hydra app (eegexp/stages/annotate.py)."""

from eegexp.stages.annotate import main

if __name__ == "__main__":
    main()
