"""``python -m eegexp.capture``: the capture stage's Hydra app (eegexp/stages/capture.py)."""

from eegexp.stages.capture import main

if __name__ == "__main__":
    main()
