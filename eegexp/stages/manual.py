"""Manual stage (paper 2.2): the more accurate ground truth of the test frames.

``python -m eegexp manual out_dir=results/tiny/annotations``

The centre pixel of each visible electrode in every test frame, and its 3D point in K
through the depth image (NaN where the depth around the click is missing), as
``annotations/manual.csv``. On a session with the simulator's truth a simulated annotator
clicks; elsewhere the annotation tool writes the file and this stage checks it.
"""

from __future__ import annotations

import logging
from pathlib import Path

import hydra
from omegaconf import DictConfig

from ..artifacts import annotations as art
from ..artifacts import capture as cap
from ..artifacts.layout import AnnotationsDir, CaptureDir
from ..capture.sim.annotator import manual_clicks
from ..core.errors import ArtifactError
from ..labels.transfer import clicks_to_3d
from . import CONF_PATH, run_app, run_stage

log = logging.getLogger("eegexp.manual")


def manual(cfg: DictConfig, progress: bool = True) -> Path:
    lc = cfg.labels
    capture_dir = CaptureDir(lc.manual_capture_dir)
    out = AnnotationsDir(cfg.out_dir).manual
    if not capture_dir.has_truth:
        if not out.exists():
            raise ArtifactError(f"{out}: no manual labels; annotate {capture_dir.path} with the annotation tool")
        art.read_manual(out, names=list(cfg.eeg_cap.electrodes))
        return out
    clicks = manual_clicks(capture_dir.path, list(cfg.eeg_cap.electrodes), lc.manual_noise_px, int(cfg.seed),
                           lc.manual_min_cos)
    df = clicks_to_3d(cap.session_frames(capture_dir), clicks, int(lc.depth_search_px))
    art.write_points(out, df)
    log.info("manual labels: %d clicks in %d frames (%d without depth) -> %s", len(df), df["frame"].nunique(),
             int(df["z"].isna().sum()), out)
    return out


@hydra.main(version_base="1.3", config_path=CONF_PATH, config_name="config")
def app(cfg: DictConfig) -> None:
    run_stage("manual", manual, cfg)


def main() -> None:
    run_app("manual", app)


if __name__ == "__main__":
    main()
