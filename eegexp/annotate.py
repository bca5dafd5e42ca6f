"""Annotate stage (paper 2.2): the electrodes marked once, in one reference frame.

``python -m eegexp.annotate out_dir=results/tiny/annotations``

Clicks (u, v) in the registered color image become 3D points in K through the depth image
(a click on a depth hole takes the depth of the nearest valid pixels within
``labels.depth_search_px``) with identity orientation, as in the paper, plus the surface
normal there (to tell later whether an electrode faces the camera). On the simulator a
simulated annotator clicks; otherwise the annotation tool writes the same
``annotations/reference.json``, and this stage only checks it.
"""

from __future__ import annotations

import logging
from pathlib import Path

import hydra
import numpy as np
from omegaconf import DictConfig

from .app import CONF_PATH, run_stage
from .camera import RGBDCamera
from .capture import frame_paths
from .errors import ArtifactError
from .io import read_json, read_png, write_json
from .labels import depth_at_click, surface_normal

log = logging.getLogger("eegexp.annotate")


def has_truth(capture_dir: Path) -> bool:
    """A session with the simulator's truth (simulated, or replayed from a simulated one), which
    the simulated annotators can click from; any other session needs a person."""
    return (Path(capture_dir) / "truth" / "electrodes.csv").exists()


def clicks_to_reference(capture_dir: Path, frame: int, names: list[str], clicks: np.ndarray, search_px: int,
                        annotator: str) -> dict:
    """The reference annotation from clicks: 3D (K, mm) via the frame's depth, normals, provenance."""
    camera = RGBDCamera.load(capture_dir / "camera.json").depth
    depth_path = frame_paths(capture_dir, frame)[1]
    depth = read_png(depth_path, color=False)
    electrodes = []
    for name, uv in zip(names, clicks):
        try:
            p, searched = depth_at_click(depth, camera, uv, search_px)
        except ValueError as e:
            raise ArtifactError(f"{depth_path}: electrode {name}: {e}") from None
        n = surface_normal(depth, camera, uv)
        electrodes.append({
            "name": name, "u": float(uv[0]), "v": float(uv[1]),
            "x": float(p[0]), "y": float(p[1]), "z": float(p[2]),
            "normal": [float(x) for x in n], "depth_search_px": searched,
        })
    return {
        "session": capture_dir.name, "frame": int(frame), "annotator": annotator,
        "units": "px (u, v in the registered image); mm (x, y, z in K)", "orientation": "identity",
        "electrodes": electrodes,
    }


def annotate(cfg: DictConfig, progress: bool = True) -> Path:
    lc = cfg.labels
    capture_dir = Path(lc.reference_capture_dir)
    out = Path(cfg.out_dir) / "reference.json"
    names = list(cfg.cap.electrodes)
    if not has_truth(capture_dir):  # a real session: a person's annotation (the annotation tool)
        if not out.exists():
            raise ArtifactError(
                f"{out}: no reference annotation; mark the electrodes of one frame of {capture_dir} with "
                "the annotation tool, which writes this file"
            )
        ref = read_json(out)
        missing = [n for n in names if n not in [e.get("name") for e in ref.get("electrodes", [])]]
        if missing:
            raise ArtifactError(f"{out}: electrode(s) {missing} of cap.electrodes are not annotated")
        log.info("reference annotation by %s, frame %s: %s", ref.get("annotator"), ref.get("frame"), out)
        return out
    from .sim.annotator import reference_clicks, reference_fiducials

    frame, clicks = reference_clicks(capture_dir, names, lc.reference_frame, lc.annotation_noise_px, int(cfg.seed))
    ref = clicks_to_reference(capture_dir, frame, names, clicks, int(lc.depth_search_px),
                              f"simulated (truth + {lc.annotation_noise_px} px noise)")
    fid = reference_fiducials(capture_dir, frame)
    if fid:
        ref["fiducials"] = fid
    write_json(out, ref)
    log.info("reference annotation of frame %d (%d electrodes) -> %s", frame, len(names), out)
    return out


@hydra.main(version_base="1.3", config_path=CONF_PATH, config_name="config")
def main(cfg: DictConfig) -> None:
    run_stage("annotate", annotate, cfg)


if __name__ == "__main__":
    main()
