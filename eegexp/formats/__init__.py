"""Writers of the file formats EEG software reads: BIDS (:mod:`.bids`), ASA ``.elc`` and BESA/EEGLAB ``.sfp``
(:mod:`.asa`), MNE FIF (:mod:`.fif`). Positions come in mm; each writer converts to its format's unit."""

from .asa import write_elc, write_sfp
from .bids import Extra, bids_folder, bids_label, bids_stem, write_bids
from .fif import write_dig

__all__ = ["Extra", "bids_folder", "bids_label", "bids_stem", "write_bids", "write_dig", "write_elc", "write_sfp"]
