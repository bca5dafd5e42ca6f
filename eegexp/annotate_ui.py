"""``python -m eegexp.annotate_ui``: the annotate_ui stage's Hydra app (eegexp/stages/annotate_ui.py)."""

from eegexp.stages.annotate_ui import main

if __name__ == "__main__":
    main()
