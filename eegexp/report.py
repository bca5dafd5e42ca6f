"""``python -m eegexp.report``: the report stage's Hydra app (eegexp/stages/report.py)."""

from eegexp.stages.report import main

if __name__ == "__main__":
    main()
