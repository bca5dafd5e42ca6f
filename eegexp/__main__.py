"""``python -m eegexp <stage> [key=value ...]``: the same as ``eegexp <stage>``."""

from .cli import main

main()
