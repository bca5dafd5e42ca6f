"""``eegexp <stage> [key=value ...]``: runs a stage's Hydra app, like ``python -m eegexp.<stage>``."""

from __future__ import annotations

import importlib
import sys
from pathlib import Path

STAGES = {
    "capture": "Move the robot through planned poses and record RGB-D frames (paper 2.1).",
    "calibrate": "Hand-eye calibration from the checkerboard session: QR24 and OpenCV's methods (paper 2.1).",
    "annotate": "The reference annotation: the electrodes of one train frame, clicks to 3D (paper 2.2).",
    "manual": "The manual labels of the test frames (paper 2.2).",
    "labels": "Transfer the reference annotation to every frame of a session, eq. (1)-(2) (paper 2.2).",
    "label_quality": "Generated labels against the manual ones (and the simulator's truth).",
    "dataset": "Crop registered color and depth to the workspace; 2D/3D targets as memory-mapped arrays (paper 2.3).",
    "train": "Train one CNN of the grid {arch}-{modality}-{target}; -m sweeps the grid (paper 2.3).",
    "evaluate": "One run on the test frames: MAE, rMAE, aCC vs generated and manual labels; latency (Table 1).",
    "report": "Table 1 (md, tex, csv), the calibration table and figures, from cached artifacts.",
    "predict": "A trained model.pt on new frames (a session, PNGs or the camera): electrode positions, latency, ONNX.",
    "export": "Electrode positions for EEG software: BIDS electrodes.tsv, ASA .elc, MNE -dig.fif (K or head frame).",
    "annotate-ui": "The annotation tool: a local web page to mark the reference frame or the manual labels.",
}

USAGE = "usage: eegexp <stage> [key=value ...]\n       eegexp annotate-ui <capture session folder> [key=value ...]\n\nstages:\n" + "\n".join(
    f"  {k:<14} {v}" for k, v in STAGES.items()
) + "\n\nHydra options work as usual, e.g. `eegexp capture --cfg job` prints the composed config.\n"


def main(argv: list[str] | None = None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        sys.stdout.write(USAGE)
        return
    stage, rest = argv[0], argv[1:]
    if stage not in STAGES:
        sys.stderr.write(f"eegexp: error: unknown stage {stage!r} (known: {', '.join(STAGES)})\n")
        sys.exit(2)
    if stage == "annotate-ui" and rest and "=" not in rest[0] and not rest[0].startswith("-"):
        # eegexp annotate-ui results/E/capture/test: that session, into results/E/annotations
        cap = Path(rest[0])
        rest = [f"annotate_ui.capture_dir={cap}", f"out_dir={cap.resolve().parent.parent / 'annotations'}", *rest[1:]]
    module = importlib.import_module(f"eegexp.{stage.replace('-', '_')}")
    sys.argv = [f"eegexp {stage}", *rest]
    module.main()


if __name__ == "__main__":
    main()
