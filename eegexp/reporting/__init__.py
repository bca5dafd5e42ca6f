"""The report: Table 1 and the calibration table (:mod:`.tables`), the figures (:mod:`.figures`).

The paper's training setting and the pipeline-check threshold live here, importing nothing: the
workflow reads the threshold at every Snakemake start (the HTML report's captions), where importing
:mod:`.tables` would import pandas (0.3 s)."""

PAPER_SETTING = {"epochs": 300, "frames": 3000, "scale": 1.0}  # paper 2.3: 300 epochs, 3000 frames, full crop
PIPELINE_CHECK_EPOCHS = 5  # up to this many epochs a grid only shows that every stage runs
