"""Export electrode positions to the formats EEG software reads.

``eegexp export export.source=results/tiny/annotations/reference.json``
``eegexp export export.source=results/tiny/runs/densenet121-rgbd-3d/predictions.parquet export.frame=3 export.frame_of_reference=head``

Sources: the reference annotation (``reference.json``), generated labels (``labels/*.parquet``)
or predictions (``runs/*/predictions.parquet``, ``predict``'s CSV): one frame's 3D positions, names
from the cap config. Written, in ``out_dir``:

- ``electrodes.tsv`` + ``coordsystem.json`` (BIDS EEG: name, x, y, z; units and the frame
  described; the anatomical landmarks where known),
- ``electrodes.elc`` (ASA, read by ``mne.channels.read_custom_montage``; mm),
- ``electrodes-dig.fif`` (an MNE ``DigMontage``: ``mne.channels.read_dig_fif``).

``export.frame_of_reference``: ``K`` (the depth camera's frame, as everything in the project)
or ``head``: MNE's head frame (the BIDS "CapTrak" convention) from the nasion (NAS) and the
left and right preauricular points (LPA, RPA) of the reference annotation: x from LPA through
RPA, y through the nasion perpendicular to x, z up, the origin on the LPA-RPA line. For a frame
other than the reference one, the fiducials are carried to it like the electrodes, by eq. (1)
and (2) with the hand-eye calibration and the frames' flange poses.
"""

from __future__ import annotations

import logging
from pathlib import Path

import hydra
import numpy as np
import pandas as pd
from omegaconf import DictConfig

from ..artifacts import capture as cap
from ..artifacts.annotations import FIDUCIALS, fiducials_of, read_manual, read_reference_json
from ..artifacts.calibration import read_handeye
from ..artifacts.labels import read_parquet
from ..artifacts.layout import CaptureDir, ExportDir, Layout
from ..artifacts.phantom import read_registration
from ..config import reference_session
from ..core import geometry as geo
from ..core.errors import ArtifactError, ConfigError
from ..formats import write_bids, write_dig, write_elc
from ..labels.transfer import carry_marked, transfer_labels
from . import CONF_PATH, run_app, run_stage

log = logging.getLogger("eegexp.export")

FORMATS = ("bids", "elc", "fif")


# --- sources ---------------------------------------------------------------------------------

def _table(path: Path) -> pd.DataFrame:
    cols = ["frame", "electrode", "x", "y", "z"]
    try:
        return read_parquet(path, cols) if path.suffix == ".parquet" else read_manual(path, cols)
    except ArtifactError as e:
        raise ArtifactError(f"{e} (export needs 3D positions: labels, 3D predictions, predict's CSV)") from None


def load_positions(source: Path, frame: int | None, names: list[str],
                   ec: DictConfig | None = None) -> tuple[int, np.ndarray, dict | None]:
    """(frame, positions (N, 3) in K, mm, in ``names``' order, fiducials in K or None) of a source.
    A reference annotation whose electrodes were marked in frames of their own is carried
    to its reference frame through the calibration (``ec``'s handeye and reference session)."""
    if not source.exists():
        raise ArtifactError(f"export.source: {source} does not exist")
    if source.suffix == ".json":
        ref = read_reference_json(source)
        els = {e["name"]: e for e in ref.get("electrodes", [])}
        missing = [n for n in names if n not in els]
        if missing:
            raise ArtifactError(f"{source}: electrode(s) {missing} of eeg_cap.electrodes are not annotated")
        if frame is not None and int(frame) != int(ref["frame"]):
            raise ConfigError(f"export.frame: {source} is the annotation of frame {ref['frame']}, not {frame}")
        xyz, fid = in_reference_frame(ref, names, source, ec)
        return int(ref["frame"]), xyz, fid
    df = _table(source)
    frames = sorted(df["frame"].unique())
    if frame is None:
        frame = int(frames[0])
        log.info("export.frame not given: frame %d, the first of %s", frame, source.name)
    rows = df[df["frame"] == int(frame)].set_index("electrode")
    if rows.empty:
        raise ConfigError(f"export.frame: {frame} is not in {source} (frames {frames[0]}..{frames[-1]})")
    missing = [n for n in names if n not in rows.index]
    if missing:
        raise ArtifactError(f"{source}: frame {frame} lacks electrode(s) {missing}")
    xyz = rows.loc[names, ["x", "y", "z"]].to_numpy(float)
    if not np.isfinite(xyz).all():
        bad = [n for n, p in zip(names, xyz) if not np.isfinite(p).all()]
        raise ArtifactError(f"{source}: frame {frame} has no 3D position for {bad}")
    return int(frame), xyz, None


def in_reference_frame(ref: dict, names: list[str], source: Path, ec: DictConfig | None):
    """A reference annotation's electrodes (N, 3) and fiducials (or None) in K of its reference frame.
    Those marked in frames of their own are carried there through the calibration
    (``ec``'s handeye and reference session), as the labels stage carries them."""
    els = {e["name"]: e for e in ref.get("electrodes", [])}
    points = [(n, els[n]) for n in names] + [(f["name"], f) for f in ref.get("fiducials", [])]
    xyz = np.array([[e["x"], e["y"], e["z"]] for _, e in points], dtype=float)
    marked = [int(e.get("frame", ref["frame"])) for _, e in points]
    if any(f != int(ref["frame"]) for f in marked):
        if ec is None:
            raise ConfigError(f"export: {source} marks points in frames of their own; carrying them to frame "
                              f"{ref['frame']} needs the calibration (export.handeye)")
        xyz = carry_marked(read_handeye(ec.handeye)[0], cap.session_frames(ec.reference_capture_dir), ref["frame"], marked,
                           [n for n, _ in points], xyz, str(source))
    fid = fiducials_of({"fiducials": [{"name": n, "x": p[0], "y": p[1], "z": p[2]}
                                      for (n, _), p in zip(points[len(names):], xyz[len(names):])]})
    return xyz[: len(names)], fid


def source_session_dir(source: Path, cfg: DictConfig) -> Path:
    """The capture session a positions table belongs to: ``export.capture_dir``, else from the file
    (``labels/{session}.parquet``; predictions are of the test session)."""
    if cfg.export.capture_dir:
        return Path(cfg.export.capture_dir)
    if source.parent.name == "labels" and source.stem in cfg.capture.sessions:
        return Layout(source.parent.parent).capture(source.stem).path
    if "predict" in source.name:
        return Path(cfg.labels.manual_capture_dir)
    return Layout(Path(cfg.paths.root)).capture(cfg.session).path


def fiducials_at(frame: int, ec: DictConfig, capture_dir: Path, registration: Path | None = None) -> dict:
    """The reference annotation's fiducials carried to ``frame`` of ``capture_dir``: by eq. (1)-(2), or by
    the frame's refined pose where ``registration`` (the labels' registration table) accepted one."""
    ref = read_reference_json(ec.reference) if Path(ec.reference).exists() else None
    fid = None if ref is None else in_reference_frame(ref, [], Path(ec.reference), ec)[1]
    if fid is None:
        raise ArtifactError(f"{ec.reference}: no fiducials (NAS, LPA, RPA) in the reference annotation; mark them "
                            "with the annotation tool (eegexp annotate-ui, reference mode) for the head frame")
    pts = np.array([fid[n] for n in FIDUCIALS], dtype=float)
    T_R_K, _ = read_handeye(ec.handeye)
    T_ref = cap.pose_of(cap.read_frames(ec.reference_capture_dir), int(ref["frame"]), str(ec.reference))
    T_j = cap.pose_of(cap.read_frames(capture_dir), frame, str(CaptureDir(capture_dir).frames_csv))
    moved = transfer_labels(T_ref, T_R_K, pts, T_j[None])[0]
    if registration is not None and Path(registration).exists():  # the labels' refined pose, where they have one
        reg = read_registration(registration).set_index("frame")
        if frame in reg.index and bool(reg.loc[frame, "accepted"]):
            T_M_K = cap.poses(reg.loc[[frame]].reset_index())[0]
            pts_M = geo.transform_points(geo.inv(T_ref) @ T_R_K, pts)  # eq. (1): the fiducials in the model frame
            moved = geo.transform_points(geo.inv(T_M_K), pts_M)
    return dict(zip(FIDUCIALS, moved))


def export(cfg: DictConfig, progress: bool = True) -> list[Path]:
    ec = cfg.export
    if not ec.source:
        raise ConfigError("export.source: give reference.json, a labels/predictions parquet or a predict CSV")
    unknown = sorted(set(ec.formats) - set(FORMATS))
    if unknown:
        raise ConfigError(f"export.formats: {unknown} unknown (known: {list(FORMATS)})")
    names = list(cfg.eeg_cap.electrodes)
    source = Path(ec.source)
    frame, xyz, fid = load_positions(source, ec.frame, names, ec)
    head = ec.frame_of_reference == "head"
    if head:
        if fid is None:
            session_dir = source_session_dir(source, cfg)
            session = Path(session_dir).name
            own = reference_session(cfg, session) if session in cfg.capture.sessions else None
            if own is not None and Path(ec.reference_capture_dir).name != own:
                L = Layout(Path(cfg.paths.root))
                raise ConfigError(f"export.reference: {ec.reference} is the annotation of session "
                                  f"{Path(ec.reference_capture_dir).name!r}, but session {session!r} is labelled by "
                                  f"{own!r}'s (another phantom); pass export.reference={L.reference_of(own)} "
                                  f"export.reference_capture_dir={L.capture(own).path}")
            fid = fiducials_at(frame, ec, session_dir, Layout(Path(cfg.paths.root)).registration(Path(session_dir).name))
        T = geo.head_transform(fid["NAS"], fid["LPA"], fid["RPA"])
        xyz = xyz @ T[:3, :3].T + T[:3, 3]
        fid = {k: T[:3, :3] @ v + T[:3, 3] for k, v in fid.items()}
        desc = ("MNE head frame (CapTrak): x from LPA through RPA, y through the nasion, z up; origin on the "
                f"LPA-RPA line; from frame {frame} of {source.name}")
    else:
        desc = (f"The depth camera frame K of the RGB-D camera (x right, y down, z along the optical axis), "
                f"frame {frame} of {source.name}")
    out = ExportDir(cfg.out_dir)
    out.path.mkdir(parents=True, exist_ok=True)
    made = []
    if "bids" in ec.formats:
        made += write_bids(out.bids_electrodes, out.bids_coordsystem, names, xyz, "head" if head else "K", desc, fid)
    if "elc" in ec.formats:
        made.append(write_elc(out.elc, names, xyz))
    if "fif" in ec.formats:
        made.append(write_dig(out.dig_fif, names, xyz, fid, head))
    log.info("exported %d electrodes of frame %d (%s frame) -> %s", len(names), frame, "head" if head else "K",
             ", ".join(p.name for p in made))
    return made


@hydra.main(version_base="1.3", config_path=CONF_PATH, config_name="config")
def app(cfg: DictConfig) -> None:
    run_stage("export", export, cfg)


def main() -> None:
    run_app("export", app)


if __name__ == "__main__":
    main()
