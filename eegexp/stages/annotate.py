"""Annotate stage (paper 2.2): the electrodes marked once, in one reference frame (or, with
``labels.reference_mode=per_electrode``, each in the frame that shows it best).

``python -m eegexp annotate out_dir=results/tiny/annotations``

Clicks (u, v) in the registered color image become 3D points in K through the depth image
(a click on a depth hole takes the depth of the nearest valid pixels within
``labels.depth_search_px``) with identity orientation, as in the paper, plus the surface
normal there. On a session with the simulator's truth a simulated annotator clicks;
otherwise the annotation tool writes the same ``annotations/reference.json``, and this stage
only checks it.
"""

from __future__ import annotations

import logging
from pathlib import Path

import hydra
from omegaconf import DictConfig

from ..artifacts import annotations as art
from ..artifacts import capture as cap
from ..artifacts.layout import AnnotationsDir, CaptureDir
from ..capture.sim.annotator import (
    fiducial_view_marks,
    reference_clicks,
    reference_clicks_per_electrode,
    reference_fiducials,
)
from ..core.errors import ArtifactError
from ..labels.transfer import clicks_to_reference
from . import CONF_PATH, run_app, run_stage

log = logging.getLogger("eegexp.annotate")


def annotate(cfg: DictConfig, progress: bool = True) -> Path:
    lc = cfg.labels
    capture_dir = CaptureDir(lc.reference_capture_dir)
    out = AnnotationsDir(cfg.out_dir).reference
    names = list(cfg.eeg_cap.electrodes)
    if not capture_dir.has_truth:  # a real session: a person's annotation (the annotation tool)
        if not out.exists():
            raise ArtifactError(
                f"{out}: no reference annotation; mark the electrodes of one frame of {capture_dir.path} with "
                "the annotation tool, which writes this file"
            )
        ref = art.read_reference_json(out, names)
        log.info("reference annotation by %s, frame %s: %s", ref.get("annotator"), ref.get("frame"), out)
        return out
    frames = None
    if lc.reference_mode == "per_electrode":  # each electrode in the frame that shows it best
        frame, frames, clicks = reference_clicks_per_electrode(capture_dir.path, names, lc.annotation_noise_px,
                                                               int(cfg.seed), int(lc.depth_search_px))
    else:
        frame, clicks = reference_clicks(capture_dir.path, names, lc.reference_frame, lc.annotation_noise_px,
                                         int(cfg.seed), int(lc.depth_search_px))
    ref = clicks_to_reference(cap.session_frames(capture_dir), frame, names, clicks, int(lc.depth_search_px),
                              f"simulated (truth + {lc.annotation_noise_px} px noise)", frames=frames)
    fid = reference_fiducials(capture_dir.path, frame, lc.digitizer_noise_mm, int(cfg.seed))
    if fid:
        ref["fiducials"] = fid
        views = fiducial_view_marks(capture_dir.path, frame, int(lc.fiducial_views or 1), lc.digitizer_noise_mm,
                                    int(cfg.seed))
        if views:
            ref["fiducial_views"] = views
            log.info("the fiducials digitized in %d more frames: %s", len(views) // len(fid),
                     sorted({v["frame"] for v in views}))
    art.write_reference(out, ref)
    spans = "" if frames is None else f", each electrode in its own frame ({len(set(frames))} frames)"
    log.info("reference annotation of frame %d (%d electrodes%s) -> %s", frame, len(names), spans, out)
    return out


@hydra.main(version_base="1.3", config_path=CONF_PATH, config_name="config")
def app(cfg: DictConfig) -> None:
    run_stage("annotate", annotate, cfg)


def main() -> None:
    run_app("annotate", app)


if __name__ == "__main__":
    main()
