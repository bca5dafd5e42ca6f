"""``python -m eegexp.export``: the export stage's Hydra app (eegexp/stages/export.py)."""

from eegexp.stages.export import main

if __name__ == "__main__":
    main()
