"""The report: Table 1 and the calibration table (:mod:`.tables`), the figures (:mod:`.figures`)."""
