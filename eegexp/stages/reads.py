"""What each stage's jobs read of the config: the keys whose resolved values a job's config digest
hashes ({session}: the job's wildcard), so that a change of any reruns the job (eegexp/workflow.py).

The workflow's knowledge, not the jobs' code: no stage imports this module, so it is in no job's code
closure, and an edit here (a key added or taken away) reruns exactly the jobs whose digests it changes.
A key added with a null default changes none (a null means what its absence means).
"""

from __future__ import annotations

READS: dict[str, tuple[str, ...]] = {
    "capture": ("seed", "rig", "eeg_cap", "calibration.checkerboard", "capture.sessions.{session}",
                "capture.workspace", "capture.mode", "capture.continuous", "capture.order",
                "capture.png_compression", "capture.plan_file"),
    "calibrate": ("seed", "calibration"),
    "annotate": ("seed", "eeg_cap", "labels.reference_frame", "labels.reference_mode", "labels.depth_search_px",
                 "labels.annotation_noise_px", "labels.fiducial_views", "labels.digitizer_noise_mm"),
    "manual": ("seed", "eeg_cap", "labels.depth_search_px", "labels.manual_noise_px", "labels.manual_min_cos"),
    "phantom": ("eeg_cap", "capture.workspace", "labels.refine", "labels.fused", "labels.electrodes", "labels.views"),
    "labels": ("labels.visible_max_distance_mm", "labels.search_radius_px", "labels.refine", "labels.electrodes",
               "labels.pixel", "labels.fiducials"),
    "label_quality": ("eeg_cap", "labels.visible_max_distance_mm", "labels.search_radius_px",
                      "labels.refine.method", "labels.electrodes", "labels.pixel", "labels.fiducials"),
    "dataset": ("eeg_cap", "labels.fiducials", "dataset.margin_px", "dataset.scale"),
    "train": ("model", "modality", "target", "train", "weights_dir"),
    "adapt": ("model", "modality", "target", "train", "weights_dir", "adapt.method"),
    "evaluate": ("model", "evaluate.latency_runs", "evaluate.runtimes", "evaluate.calibration_frames",
                 "train.device"),
    "report": ("experiment_name", "grid.archs", "grid.modalities", "grid.targets", "report.allow_missing"),
    "track": ("experiment_name", "grid.archs", "grid.modalities", "grid.targets", "tracking"),
    "predict": (),
    "export": (),
    "localize": ("eeg_cap", "localize.frames", "localize.source", "localize.runtime", "localize.registration",
                 "localize.fiducials", "localize.fiducials_file", "localize.subject", "localize.bids_session",
                 "localize.formats", "localize.method"),
    "annotate-ui": (),
}
