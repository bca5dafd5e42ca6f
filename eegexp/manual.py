"""Manual stage (paper 2.2): the more accurate ground truth of the test frames.

``python -m eegexp.manual out_dir=results/tiny/annotations``

The centre pixel of each visible electrode in every test frame, and its 3D point in K
through the depth image (NaN where the depth around the click is missing). Writes
``annotations/manual.csv``: frame, electrode, u, v (px), x, y, z (mm). On the simulator a
simulated annotator clicks; elsewhere the annotation tool writes the file.
"""

from __future__ import annotations

import logging
from pathlib import Path

import hydra
import numpy as np
import pandas as pd
from omegaconf import DictConfig

from .app import CONF_PATH, run_stage
from .camera import RGBDCamera
from .capture import frame_paths
from .errors import ArtifactError
from .io import read_csv, read_png, write_csv
from .annotate import has_truth
from .labels import depth_at_click

log = logging.getLogger("eegexp.manual")

MANUAL_COLUMNS = ["frame", "electrode", "u", "v", "x", "y", "z"]


def clicks_to_3d(capture_dir: Path, clicks: pd.DataFrame, search_px: int) -> pd.DataFrame:
    """Add x, y, z (K, mm) to manual clicks through each frame's depth."""
    camera = RGBDCamera.load(capture_dir / "camera.json").depth
    xyz = np.full((len(clicks), 3), np.nan)
    for fr, idx in clicks.groupby("frame").groups.items():
        depth = read_png(frame_paths(capture_dir, int(fr))[1], color=False)
        for k in idx:
            try:
                xyz[clicks.index.get_loc(k)] = depth_at_click(depth, camera, clicks.loc[k, ["u", "v"]].to_numpy(float),
                                                              search_px)[0]
            except ValueError:
                pass  # a click with no depth nearby keeps its pixel label, not a 3D one
    out = clicks.copy()
    out[["x", "y", "z"]] = xyz
    return out[MANUAL_COLUMNS]


def manual(cfg: DictConfig, progress: bool = True) -> Path:
    lc = cfg.labels
    capture_dir = Path(lc.manual_capture_dir)
    out = Path(cfg.out_dir) / "manual.csv"
    names = list(cfg.cap.electrodes)
    if not has_truth(capture_dir):
        if not out.exists():
            raise ArtifactError(f"{out}: no manual labels; annotate {capture_dir} with the annotation tool")
        read_csv(out, MANUAL_COLUMNS)
        return out
    from .sim.annotator import manual_clicks

    clicks = manual_clicks(capture_dir, names, lc.manual_noise_px, int(cfg.seed), lc.manual_min_cos)
    df = clicks_to_3d(capture_dir, clicks, int(lc.depth_search_px))
    write_csv(out, df)
    log.info("manual labels: %d clicks in %d frames (%d without depth) -> %s", len(df), df["frame"].nunique(),
             int(df["z"].isna().sum()), out)
    return out


@hydra.main(version_base="1.3", config_path=CONF_PATH, config_name="config")
def main(cfg: DictConfig) -> None:
    run_stage("manual", manual, cfg)


if __name__ == "__main__":
    main()
