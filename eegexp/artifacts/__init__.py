"""The artifact contract as code: where every file of a study lives (:class:`Layout`) and, one
module per family, what each file holds (columns, keys, units) with the only readers and
writers of those files (atomic writes).

- :mod:`~eegexp.artifacts.capture`: frames.csv, frame PNGs, camera.json, rig.json, journal, truth/
- :mod:`~eegexp.artifacts.calibration`: handeye.json, report.csv, detections.csv
- :mod:`~eegexp.artifacts.annotations`: reference.json, manual.csv, the annotation tool's progress
- :mod:`~eegexp.artifacts.labels`: labels/{session}.parquet, quality.csv
- :mod:`~eegexp.artifacts.dataset`: the memory-mapped arrays and meta.json
- :mod:`~eegexp.artifacts.runs`: model.pt, history.csv, train.json, predictions.parquet, metrics.json
- :mod:`~eegexp.artifacts.report`: report/, predict/, export/
- :mod:`~eegexp.artifacts.localize`: localize/{session}/, a subject's montage
- :mod:`~eegexp.artifacts.tracking`: tracking/, the study's runs in MLflow and TensorBoard

``docs/artifacts.md`` is rendered from these modules (``python -m eegexp.artifacts.docs``).
"""

from ..core.io import remove_stale_temporaries
from .layout import SESSIONS, CaptureDir, DatasetDir, Layout, RunDir, run_name

__all__ = ["SESSIONS", "CaptureDir", "DatasetDir", "Layout", "RunDir", "remove_stale_temporaries", "run_name"]
