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

from .app import CONF_PATH, run_stage
from .errors import ArtifactError, ConfigError
from .io import atomic_write_text, read_csv, read_json, write_json

log = logging.getLogger("eegexp.export")

FIDUCIALS = ("NAS", "LPA", "RPA")
FORMATS = ("bids", "elc", "fif")


def head_transform(nas: np.ndarray, lpa: np.ndarray, rpa: np.ndarray) -> np.ndarray:
    """``T_head_K``: MNE's head frame from three fiducials given in K (mm)."""
    nas, lpa, rpa = (np.asarray(p, dtype=float) for p in (nas, lpa, rpa))
    x = rpa - lpa
    if np.linalg.norm(x) < 1e-6:
        raise ArtifactError("fiducials: LPA and RPA coincide")
    x /= np.linalg.norm(x)
    origin = lpa + ((nas - lpa) @ x) * x
    y = nas - origin
    if np.linalg.norm(y) < 1e-6:
        raise ArtifactError("fiducials: the nasion lies on the LPA-RPA line")
    y /= np.linalg.norm(y)
    z = np.cross(x, y)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z])
    T[:3, 3] = -T[:3, :3] @ origin
    return T


# --- sources ---------------------------------------------------------------------------------

def _table(path: Path) -> pd.DataFrame:
    df = pd.read_parquet(path) if path.suffix == ".parquet" else read_csv(path)
    missing = {"frame", "electrode", "x", "y", "z"} - set(df.columns)
    if missing:
        raise ArtifactError(f"{path}: no column(s) {sorted(missing)} (3D positions: labels, 3D predictions)")
    return df


def load_positions(source: Path, frame: int | None, names: list[str]) -> tuple[int, np.ndarray, dict | None]:
    """(frame, positions (N, 3) in K, mm, in ``names``' order, fiducials in K or None) of a source."""
    if not source.exists():
        raise ArtifactError(f"export.source: {source} does not exist")
    if source.suffix == ".json":
        ref = read_json(source)
        els = {e["name"]: e for e in ref.get("electrodes", [])}
        missing = [n for n in names if n not in els]
        if missing:
            raise ArtifactError(f"{source}: electrode(s) {missing} of cap.electrodes are not annotated")
        if frame is not None and int(frame) != int(ref["frame"]):
            raise ConfigError(f"export.frame: {source} is the annotation of frame {ref['frame']}, not {frame}")
        xyz = np.array([[els[n]["x"], els[n]["y"], els[n]["z"]] for n in names], dtype=float)
        fid = {f["name"]: np.array([f["x"], f["y"], f["z"]], float) for f in ref.get("fiducials", [])}
        return int(ref["frame"]), xyz, (fid if set(FIDUCIALS) <= set(fid) else None)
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


def source_session_dir(source: Path, cfg: DictConfig) -> Path:
    """The capture session a positions table belongs to: ``export.capture_dir``, else from the file
    (``labels/{session}.parquet``; predictions are of the test session)."""
    if cfg.export.capture_dir:
        return Path(cfg.export.capture_dir)
    root = Path(cfg.paths.root) / "capture"
    if source.parent.name == "labels" and source.stem in ("calib", "train", "test"):
        return source.parent.parent / "capture" / source.stem
    return Path(cfg.labels.manual_capture_dir) if "predict" in source.name else root / cfg.session


def fiducials_at(frame: int, ec: DictConfig, capture_dir: Path) -> dict:
    """The reference annotation's fiducials carried to ``frame`` of ``capture_dir``."""
    from .calibrate import load_handeye
    from .labels import frame_pose, transfer_labels

    ref = read_json(ec.reference) if Path(ec.reference).exists() else None
    fid = {f["name"]: f for f in (ref or {}).get("fiducials", [])}
    if not set(FIDUCIALS) <= set(fid):
        raise ArtifactError(f"{ec.reference}: no fiducials (NAS, LPA, RPA) in the reference annotation; mark them "
                            "with the annotation tool (eegexp annotate-ui, reference mode) for the head frame")
    pts = np.array([[fid[n]["x"], fid[n]["y"], fid[n]["z"]] for n in FIDUCIALS], dtype=float)
    T_R_K, _ = load_handeye(ec.handeye)
    T_ref = frame_pose(read_csv(Path(ec.reference_capture_dir) / "frames.csv"), int(ref["frame"]), str(ec.reference))
    T_j = frame_pose(read_csv(Path(capture_dir) / "frames.csv"), frame, f"{capture_dir}/frames.csv")
    moved = transfer_labels(T_ref, T_R_K, pts, T_j[None])[0]
    return dict(zip(FIDUCIALS, moved))


# --- writers -----------------------------------------------------------------------------------

def write_bids(out: Path, names: list[str], xyz: np.ndarray, frame_name: str, description: str,
               fid: dict | None) -> list[Path]:
    tsv = pd.DataFrame({"name": names, "x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2], "type": "cup",
                        "material": "n/a"})
    atomic_write_text(out / "electrodes.tsv", tsv.to_csv(sep="\t", index=False, float_format="%.3f", na_rep="n/a"))
    coord = {"EEGCoordinateSystem": "CapTrak" if frame_name == "head" else "Other",
             "EEGCoordinateUnits": "mm", "EEGCoordinateSystemDescription": description}
    if fid is not None:
        coord.update({"AnatomicalLandmarkCoordinates": {k: [round(float(c), 3) for c in v] for k, v in fid.items()},
                      "AnatomicalLandmarkCoordinateSystem": coord["EEGCoordinateSystem"],
                      "AnatomicalLandmarkCoordinateUnits": "mm"})
    write_json(out / "coordsystem.json", coord)
    return [out / "electrodes.tsv", out / "coordsystem.json"]


def write_elc(path: Path, names: list[str], xyz: np.ndarray) -> Path:
    lines = ["# ASA electrode file (eegexp)", "ReferenceLabel\tavg", "UnitPosition\tmm", f"NumberPositions=\t{len(names)}",
             "Positions", *(f"{p[0]:.3f}\t{p[1]:.3f}\t{p[2]:.3f}" for p in xyz), "Labels", *names]
    return atomic_write_text(path, "\n".join(lines) + "\n")


def write_dig(path: Path, names: list[str], xyz: np.ndarray, fid: dict | None, head: bool) -> Path:
    import tempfile

    import mne

    kw = {k.lower() if k != "NAS" else "nasion": v / 1000.0 for k, v in (fid or {}).items()}
    montage = mne.channels.make_dig_montage(ch_pos={n: p / 1000.0 for n, p in zip(names, xyz)},
                                            coord_frame="head" if head else "unknown", **kw)
    with tempfile.TemporaryDirectory(dir=path.parent) as tmp:  # MNE writes in place: write aside, then rename
        tmp_path = Path(tmp) / path.name
        montage.save(tmp_path, overwrite=True, verbose=False)
        tmp_path.replace(path)
    return path


def export(cfg: DictConfig, progress: bool = True) -> list[Path]:
    ec = cfg.export
    if not ec.source:
        raise ConfigError("export.source: give reference.json, a labels/predictions parquet or a predict CSV")
    unknown = sorted(set(ec.formats) - set(FORMATS))
    if unknown:
        raise ConfigError(f"export.formats: {unknown} unknown (known: {list(FORMATS)})")
    names = list(cfg.cap.electrodes)
    source = Path(ec.source)
    frame, xyz, fid = load_positions(source, ec.frame, names)
    head = ec.frame_of_reference == "head"
    if head:
        if fid is None:
            fid = fiducials_at(frame, ec, source_session_dir(source, cfg))
        T = head_transform(fid["NAS"], fid["LPA"], fid["RPA"])
        xyz = xyz @ T[:3, :3].T + T[:3, 3]
        fid = {k: T[:3, :3] @ v + T[:3, 3] for k, v in fid.items()}
        desc = ("MNE head frame (CapTrak): x from LPA through RPA, y through the nasion, z up; origin on the "
                f"LPA-RPA line; from frame {frame} of {source.name}")
    else:
        desc = (f"The depth camera frame K of the RGB-D camera (x right, y down, z along the optical axis), "
                f"frame {frame} of {source.name}")
    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    made = []
    if "bids" in ec.formats:
        made += write_bids(out, names, xyz, "head" if head else "K", desc, fid)
    if "elc" in ec.formats:
        made.append(write_elc(out / "electrodes.elc", names, xyz))
    if "fif" in ec.formats:
        made.append(write_dig(out / "electrodes-dig.fif", names, xyz, fid, head))
    log.info("exported %d electrodes of frame %d (%s frame) -> %s", len(names), frame, "head" if head else "K",
             ", ".join(p.name for p in made))
    return made


@hydra.main(version_base="1.3", config_path=CONF_PATH, config_name="config")
def main(cfg: DictConfig) -> None:
    run_stage("export", export, cfg)


if __name__ == "__main__":
    main()
