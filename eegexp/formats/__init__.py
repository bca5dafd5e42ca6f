"""Writers of the file formats EEG software reads: BIDS (:mod:`.bids`), ASA (:mod:`.asa`), MNE FIF
(:mod:`.fif`). Positions come in mm; each writer converts to its format's unit."""

from .asa import write_elc
from .bids import write_bids
from .fif import write_dig

__all__ = ["write_bids", "write_dig", "write_elc"]
