"""``python -m eegexp.manual``: the manual stage's Hydra app (eegexp/stages/manual.py)."""

from eegexp.stages.manual import main

if __name__ == "__main__":
    main()
