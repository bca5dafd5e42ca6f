"""``python -m eegexp.phantom``: the phantom stage's Hydra app (eegexp/stages/phantom.py)."""

from eegexp.stages.phantom import main

if __name__ == "__main__":
    main()
