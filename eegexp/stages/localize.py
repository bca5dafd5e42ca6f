"""Localize: a subject's montage from an RGB-D session and a trained network, in the files EEG software loads.

``eegexp localize localize.input=results/tiny/capture/test``  (the model of ``localize.run``)
``eegexp localize localize.model=runs/densenet121-rgbd-3d/model.pt localize.input=my_recording localize.subject=07``

Every frame through the network; the frames registered to each other from their depth and colour (no
robot pose needed; ``localize.registration=flange`` seeds them with a rig's); each electrode's views
fused (outliers rejected) with its uncertainty; the head frame from the fiducials (predicted where the
model learned them, else marked on one frame: ``localize.fiducials``), else K of the reference frame.
Writes, in ``out_dir`` (``localize/{session}/``): the BIDS electrodes.tsv/.json and coordsystem.json under
``bids/sub-<label>/[ses-<label>/]eeg/``, ``montage.elc``, ``montage.sfp``, ``montage-dig.fif``, a table and a
figure, each frame's registration and views; on the simulator its error against the truth
(accuracy.json); montage.json last.
"""

from __future__ import annotations

import dataclasses
import logging
import re
import time
from pathlib import Path

import hydra
import numpy as np
import pandas as pd
from omegaconf import DictConfig

from ..artifacts import capture as cap
from ..artifacts import localize as art
from ..artifacts import runs
from ..artifacts.annotations import read_fiducial_marks
from ..artifacts.calibration import depth_offset_for, read_handeye
from ..artifacts.dataset import read_dataset
from ..artifacts.labels import read_parquet
from ..artifacts.layout import CaptureDir, Layout, LocalizeDir
from ..artifacts.report import write_figure, write_text
from ..calibration.depth import with_depth_offset
from ..core import geometry as geo
from ..core.camera import PinholeCamera
from ..core.data import FIDUCIALS, SessionFrames, electrode_index, to_array
from ..core.errors import ArtifactError, ConfigError
from ..formats import Extra, bids_folder, bids_label, bids_stem, write_bids, write_dig, write_elc, write_sfp
from ..learn.data import crop_box_of, from_crop, model_window, split
from ..localize.fiducials import FiducialOffsets, learn_offsets, learn_ray_offsets
from ..localize.fuse import fiducial_errors, rigid_residuals
from ..localize.montage import Montage, localize
from ..localize.register import given_poses, reference_index
from ..localize.settings import LocalizeSettings
from ..localize.snap import frame_blobs
from ..reporting.montage import montage_figure, montage_markdown
from . import CONF_PATH, run_app, run_stage, settings
from .runtime import network_runtime

log = logging.getLogger("eegexp.localize")

FORMATS = ("bids", "elc", "sfp", "fif")


# --- inputs ----------------------------------------------------------------------------------------

def session_of(lc: DictConfig) -> SessionFrames:
    """The session to localize (a rig's capture, or a recording without poses: frames/ and camera.json),
    restricted to ``localize.frames``."""
    folder = Path(lc.input)
    if not folder.is_dir():
        raise ArtifactError(f"localize.input: {folder} is not a folder (an RGB-D session or recording)")
    session = cap.session_frames(folder) if CaptureDir(folder).frames_csv.exists() else cap.recording_frames(folder)
    if lc.frames is None:
        return session
    want = [int(f) for f in lc.frames]
    missing = sorted(set(want) - set(session.frames.tolist()))
    if missing:
        raise ConfigError(f"localize.frames: {missing} are not frames of {folder}")
    keep = np.isin(session.frames, want)
    return dataclasses.replace(session, frames=session.frames[keep], poses=session.poses[keep])


def depth_corrected(lc: DictConfig, session: SessionFrames) -> SessionFrames:
    """``session`` with ``localize.handeye``'s measured depth offset taken out of its depth, where
    ``localize.depth_offset`` asks for it (as the labels stages take it out: ``labels.depth_offset``)."""
    if not lc.depth_offset:
        return session
    off = depth_offset_for(lc.handeye, "localize.depth_offset")
    log.info("depth: %+.2f mm taken out of every frame (%s's measured offset, localize.depth_offset)", off, lc.handeye)
    return with_depth_offset(session, off)


def network(cfg: DictConfig, session: SessionFrames) -> tuple[dict, Path]:
    """The checkpoint that localizes (``localize.model``, else ``localize.run``'s), checked against the session."""
    lc = cfg.localize
    path = Path(lc.model) if lc.model else Layout(Path(cfg.paths.root)).run(lc.run).model
    ck = runs.read_model(path)
    model_window(ck, session.camera.depth, f"localize.input ({path})")  # the frames hold the model's window
    return ck, path


def network_points(ck: dict, model_path: Path, runtime: str, session: SessionFrames, s: LocalizeSettings, progress: bool,
                   calibration_dir: str | None = None, calibration_frames: int = 16
                   ) -> tuple[np.ndarray, np.ndarray, list | None, str, str, object]:
    """Each frame's points (F, N, 3) in K of the frame and their pixels (F, N, 2), from the trained network
    under ``runtime`` (``auto``: :func:`eegexp.stages.runtime.network_runtime`; an int8 one calibrated on
    ``calibration_dir``'s frames); where ``s.snap``, each frame's light blobs around its predicted electrodes
    (:func:`eegexp.localize.snap.frame_blobs`, found while its images are decoded); the runtime run and
    why, and what runs it."""
    import torch

    from ..learn.inference import example_input, make_runner
    from ..learn.models import model_from_checkpoint
    from ..localize.predictions import network_points as predict

    device = torch.device("cpu")
    model = model_from_checkpoint(ck, device)
    runtime, why, calib = network_runtime(runtime, model, ck, model_path, "localize.runtime", calibration_dir,
                                          calibration_frames, len(session.frames))
    runner = make_runner(model, runtime, device, example_input(ck), calib)
    window = model_window(ck, session.camera.depth, f"localize.input ({model_path})")
    found = predict(runner, ck, session, window, int(s.depth_search_px), progress=progress,
                    per_frame=blob_finder(ck["electrodes"], session, s))
    return (*found, runtime, why, runner)


def blob_finder(names: list[str], session: SessionFrames, s: LocalizeSettings):
    """What the snap matches a frame's predicted electrodes to (:func:`eegexp.localize.snap.frame_blobs`), as
    a function of the frame's depth, colour and predicted points (in ``names``' order) that the prediction
    calls while it has them decoded; None where ``s.snap`` is off."""
    if not s.snap:
        return None
    el = electrode_index(names)

    def blobs(depth, color, points):
        return frame_blobs(depth, color, session.camera, points[el], s.crop_margin_mm, s.blob_whiteness,
                           *map(int, s.blob_pixels))

    return blobs


def held_out_offsets(ck: dict, runner, dataset_dir: str | None, where: str) -> FiducialOffsets | None:
    """What a network's fiducials lack on the frames of its training dataset it was validated on, not
    trained on (a 3D network's: :func:`eegexp.localize.fiducials.learn_offsets`; a 2D network's, from the
    rays through its pixels: :func:`~eegexp.localize.fiducials.learn_ray_offsets`); None, said in a line,
    where the model has no fiducials or no dataset is given."""
    from ..learn.inference import predict_arrays

    names = list(ck["electrodes"])
    if not set(FIDUCIALS) <= set(names):
        return None
    if not dataset_dir:
        log.info("%s: the fiducials as the network puts them (no localize.calibration_dataset_dir: no held-out "
                 "frames to measure their error on)", where)
        return None
    ds = read_dataset(dataset_dir)
    train = ck["config"]["train"]
    _, val = split(len(ds["rgb"]), float(train["val_fraction"]), int(train["seed"]))
    if not len(val):
        log.info("%s: the fiducials as the network puts them (its training held no frame out)", where)
        return None
    frames = {k: np.asarray(ds[k])[val] for k in ("rgb", "depth")}
    predicted = predict_arrays(runner, ck, frames, None)
    labels = np.asarray(ds["targets_3d"], dtype=float)[val]  # (F, N, 3), mm in K
    el, fi = electrode_index(names), [names.index(n) for n in FIDUCIALS]
    if ck["target"] == "3d":
        off = learn_offsets(predicted, labels, el, fi)
    else:  # pixels inside the crop: the rays of the dataset's camera through them
        meta = ds["meta"]
        if meta.get("depth_camera") is None:
            log.info("%s: the fiducials as the network puts them (%s records no camera to cast rays from)", where,
                     dataset_dir)
            return None
        camera = PinholeCamera.from_dict(meta["depth_camera"], f"{dataset_dir}: depth_camera")
        px = from_crop(predicted[:, fi], crop_box_of(meta))
        off = learn_ray_offsets(camera.backproject_pixels(px, np.ones(px.shape[:-1])), labels, el, fi)
    log.info("%s: the network's fiducials corrected by their error on %d held-out frames of %s: NAS %.1f, "
             "LPA %.1f, RPA %.1f mm", where, off.n_frames, dataset_dir, *np.linalg.norm(off.offsets, axis=1))
    return off


def label_table(cfg: DictConfig, session: SessionFrames) -> tuple[list[str], pd.DataFrame, Path]:
    """(names, table, path) of the session's generated labels: the cap's electrodes, then the fiducials they have."""
    path = Path(cfg.localize.labels) if cfg.localize.labels else Layout(Path(cfg.paths.root)).labels(session.name)
    df = read_parquet(path, ["frame", "electrode", "x", "y", "z"])
    have = set(df["electrode"])
    return [n for n in cfg.eeg_cap.electrodes if n in have] + [n for n in FIDUCIALS if n in have], df, path


def true_head_poses(folder: Path, frames: np.ndarray) -> np.ndarray:
    """``T_K_H`` (F, 4, 4) of the simulator's truth: the head in K of each of ``frames``."""
    tp = cap.read_truth_poses(folder).set_index("frame")
    missing = sorted(set(np.asarray(frames).tolist()) - set(tp.index))
    if missing:
        raise ArtifactError(f"{CaptureDir(folder).truth_poses}: frames {missing[:5]} missing")
    return geo.pose_to_T(tp.loc[frames, ["K_x", "K_y", "K_z", "K_rx", "K_ry", "K_rz"]].to_numpy(float))


def truth_poses(folder: Path, session: SessionFrames, ref: int) -> np.ndarray:
    """``T_M_K`` (F, 4, 4) from the simulator's true head poses: K of frame j into K of the reference frame."""
    T_K_H = true_head_poses(folder, session.frames)
    return T_K_H[ref] @ geo.inv(T_K_H)


def flange_seeds(cfg: DictConfig, session: SessionFrames, ref: int) -> np.ndarray:
    """``T_M_K`` (F, 4, 4) by eq. (2): ``inv(T_R_K) T_R_EF^ref inv(T_R_EF^j) T_R_K``."""
    if not np.isfinite(session.poses).all():
        raise ConfigError(f"localize.registration=flange: {cfg.localize.input} has no flange poses (a recording "
                          "without frames.csv); localize.registration=images registers it from the images")
    T_R_K, _ = read_handeye(cfg.localize.handeye)
    T = session.T_R_EF
    return geo.inv(T_R_K) @ T[ref] @ geo.inv(T) @ T_R_K


def clicked_fiducials(lc: DictConfig) -> dict[str, list[tuple[int, np.ndarray]]] | None:
    """NAS, LPA, RPA of ``localize.fiducials_file`` (the annotation tool's fiducials.json, or a reference
    annotation with its fiducials and fiducial_views): each's marks, its frame and its point in K of that frame."""
    if not lc.fiducials_file:
        return None
    try:
        return read_fiducial_marks(lc.fiducials_file)
    except ArtifactError as e:
        raise ArtifactError(f"localize.fiducials_file: {e}") from None


# --- outputs ---------------------------------------------------------------------------------------

def montage_table(m: Montage) -> pd.DataFrame:
    rows = [{"name": n, "kind": "electrode", "x": p[0], "y": p[1], "z": p[2], "n_views": int(k), "n_rejected": int(r),
             "spread_mm": sp, "ci95_mm": ci}
            for n, p, k, r, sp, ci in zip(m.names, m.points, m.n_views, m.n_rejected, m.spread_mm, m.ci95_mm)]
    for n, p in (m.fiducials or {}).items():
        k, r, sp, ci = m.fiducial_stats.get(n, (0, 0, np.nan, np.nan))  # 0 views: marked, not fused
        rows.append({"name": n, "kind": "fiducial", "x": p[0], "y": p[1], "z": p[2], "n_views": k, "n_rejected": r,
                     "spread_mm": sp, "ci95_mm": ci})
    return pd.DataFrame(rows)


def registration_table(m: Montage) -> pd.DataFrame:
    p = m.poses
    pose = np.full((len(p.frames), 6), np.nan)
    ok = np.isfinite(p.T_M_K).all((1, 2))
    if ok.any():
        pose[ok] = geo.T_to_pose(p.T_M_K[ok])
    df = pd.DataFrame({"frame": p.frames, "accepted": p.accepted, "reason": p.reason, "fitness": p.fitness,
                       "rmse_mm": p.rmse_mm})
    df[["x", "y", "z", "rx", "ry", "rz"]] = pose
    return df


def views_table(m: Montage, names: list[str]) -> pd.DataFrame:
    f, i = np.nonzero(np.isfinite(m.views_M).all(-1))
    p = m.views_M[f, i]
    return pd.DataFrame({"frame": m.poses.frames[f], "name": np.asarray(names)[i], "x": p[:, 0], "y": p[:, 1],
                         "z": p[:, 2], "kept": m.kept[f, i]})


def write_files(out: LocalizeDir, m: Montage, subject: str, ses: str | None, formats: list[str]) -> list[Path]:
    head = m.frame == "head"
    stem = bids_stem(subject, ses, "CapTrak" if head else "Other")
    made: list[Path] = []
    if "bids" in formats:
        folder = bids_folder(out.bids_root, subject, ses)
        folder.mkdir(parents=True, exist_ok=True)
        extra = {"n_views": Extra(m.n_views, "frames whose view of the electrode the fusion kept"),
                 "spread": Extra(np.round(m.spread_mm, 3), "RMS distance of the kept views from the position", "mm"),
                 "ci95": Extra(np.round(m.ci95_mm, 3), "radius of the position's 95 % confidence ball (independent, "
                               "isotropic views: a lower bound)", "mm")}
        made += write_bids(folder / f"{stem}_electrodes.tsv", folder / f"{stem}_coordsystem.json", m.names, m.points,
                           m.frame, "MNE head frame (CapTrak): x from LPA through RPA, y through the nasion, z up, "
                           "origin on the LPA-RPA line" if head else m.description, m.fiducials, extra, m.description)
    if "elc" in formats:
        made.append(write_elc(out.elc, m.names, m.points, m.fiducials))
    if "sfp" in formats:
        made.append(write_sfp(out.sfp, m.names, m.points, m.fiducials))
    if "fif" in formats:
        made.append(write_dig(out.dig_fif, m.names, m.points, m.fiducials, head))
    return made


# --- against the simulator's truth -----------------------------------------------------------------

def _stats(e: np.ndarray) -> dict:
    e = e[np.isfinite(e)]
    return {"mean": float(e.mean()), "median": float(np.median(e)), "p95": float(np.percentile(e, 95)),
            "max": float(e.max()), "n": int(len(e))}


def accuracy(folder: Path, m: Montage, session: SessionFrames, one_frame_M: np.ndarray) -> dict:
    """The montage against the truth in the true head frame (or in M where the montage has no head frame)."""
    static = cap.read_truth_static(folder) or {}
    if "electrodes_H" not in static:
        raise ArtifactError(f"{CaptureDir(folder).truth_static}: no electrodes (not a head session)")
    ref = m.poses.reference
    T_M_H = true_head_poses(folder, session.frames[ref:ref + 1])[0]  # M is K of the reference frame
    el_H = dict(zip(static["electrode_names"], np.asarray(static["electrodes_H"], dtype=float)))
    true_M = geo.transform_points(T_M_H, np.array([el_H[n] for n in m.names]))
    fid_true_M = dict(zip(static["fiducial_names"], geo.transform_points(T_M_H, np.asarray(static["fiducials_H"], float))))
    T_true = geo.head_transform(fid_true_M["NAS"], fid_true_M["LPA"], fid_true_M["RPA"]) if m.frame == "head" else np.eye(4)
    truth = geo.transform_points(T_true, true_M)
    err = np.linalg.norm(m.points - truth, axis=1)
    rig = rigid_residuals(m.points, truth)
    one = geo.transform_points(m.T_frame_M, one_frame_M)
    rec = {"frame": m.frame,
           "electrodes": {**_stats(err), **{f"rigid_{k}": v for k, v in _stats(rig).items() if k != "n"}},
           "per_electrode": {n: {"error_mm": float(a), "rigid_error_mm": float(b)} for n, a, b in zip(m.names, err, rig)},
           "one_frame": {**_stats(np.linalg.norm(one - truth, axis=1)),
                         **{f"rigid_{k}": v for k, v in _stats(rigid_residuals(one, truth)).items() if k != "n"}}}
    if m.fiducials is not None:
        T_M_frame = geo.inv(m.T_frame_M)
        rec.update(fiducial_errors(geo.transform_points(T_M_frame, m.points), true_M,
                                   {n: geo.transform_points(T_M_frame, p) for n, p in m.fiducials.items()}, fid_true_M,
                                   m.T_frame_M, T_true, head=m.frame == "head"))
    return rec


# --- the stage -------------------------------------------------------------------------------------

def run(cfg: DictConfig, progress: bool = True) -> Path:
    lc = cfg.localize
    s = settings(LocalizeSettings, lc.method)
    unknown = sorted(set(lc.formats) - set(FORMATS))
    if unknown:
        raise ConfigError(f"localize.formats: {unknown} unknown (known: {list(FORMATS)})")
    subject = bids_label(lc.subject or re.sub(r"[^A-Za-z0-9]", "", Path(lc.input).name) or "01", "localize.subject")
    ses = bids_label(lc.bids_session, "localize.bids_session") if lc.bids_session else None
    session = depth_corrected(lc, session_of(lc))
    clicks = clicked_fiducials(lc)
    if lc.source == "network":
        ck, source = network(cfg, session)
        names = list(ck["electrodes"])
    else:
        names, labels, source = label_table(cfg, session)
    if lc.fiducials == "head" and clicks is None and not set(FIDUCIALS) <= set(names):
        raise ConfigError(f"localize.fiducials=head: {source} has no fiducials (NAS, LPA, RPA; made with "
                          "labels.fiducials=false) and no localize.fiducials_file is given")
    if lc.fiducials == "marked" and clicks is None:
        raise ConfigError("localize.fiducials=marked: no localize.fiducials_file (the annotation tool's fiducials.json: "
                          "eegexp annotate-ui SESSION annotate_ui.mode=fiducials)")
    t0 = time.perf_counter()
    fid_px, runtime, offsets, blobs = None, None, None, None
    if lc.source == "network":
        points, pixels, blobs, runtime, runtime_why, runner = network_points(ck, source, lc.runtime, session, s,
                                                                             progress, lc.calibration_dataset_dir,
                                                                             int(lc.calibration_frames))
        if ck["target"] == "2d" and set(FIDUCIALS) <= set(names):  # hidden landmarks: rays, not the depth there
            fid_px = pixels[:, [names.index(n) for n in FIDUCIALS]]
        if lc.fiducials in ("auto", "head"):
            offsets = held_out_offsets(ck, runner, lc.calibration_dataset_dir, str(lc.input))
    else:
        points = to_array(labels, session.frames, names, ["x", "y", "z"])
    if lc.fiducials == "marked":  # the head frame from the marks, whatever fiducials the points have
        keep = electrode_index(names)
        points, names, fid_px, offsets = points[:, keep], [names[i] for i in keep], None, None
    t1 = time.perf_counter()
    ref = reference_index(points[:, electrode_index(names)])
    poses, seeds = None, None
    if lc.registration == "truth":
        if not CaptureDir(lc.input).has_truth:
            raise ConfigError(f"localize.registration=truth: {lc.input} has no simulator truth")
        poses = given_poses(session.frames, truth_poses(Path(lc.input), session, ref), ref, "the simulator's true poses")
    elif lc.registration == "flange":
        seeds = flange_seeds(cfg, session, ref)
    m = localize(session, points, names, s, poses=poses, seeds=seeds, fiducials_K=clicks,
                 head=lc.fiducials != "none", workers=int(lc.workers), progress=progress, where=str(lc.input),
                 points_from="predicted by a network" if lc.source == "network" else "of the generated labels",
                 snap=lc.source == "network", fiducial_pixels=fid_px, fiducial_offsets=offsets, blobs=blobs)
    t2 = time.perf_counter()
    out = LocalizeDir(cfg.out_dir)
    out.path.mkdir(parents=True, exist_ok=True)
    table = montage_table(m)
    art.write_montage_table(out.montage, table)
    art.write_registration(out.registration, registration_table(m))
    art.write_views(out.views, views_table(m, names))
    made = write_files(out, m, subject, ses, list(lc.formats))
    title = f"sub-{subject}" + (f" ses-{ses}" if ses else "") + f": {len(m.names)} electrodes from {len(session.frames)} frames"
    kept = m.views_M[m.kept]
    write_text(out.markdown, montage_markdown(table, title, m.description))
    write_figure(out.figure, montage_figure(table, geo.transform_points(m.T_frame_M, kept) if len(kept) else kept,
                                             title, m.frame))
    if CaptureDir(lc.input).has_truth:
        acc = accuracy(Path(lc.input), m, session, points[ref][[names.index(n) for n in m.names]])
        art.write_accuracy(out.accuracy, acc)
        e = acc["electrodes"]
        hf = acc.get("head_frame_to_electrodes")
        log.info("against the truth (%s frame): mean %.2f mm, median %.2f, p95 %.2f; one frame %.2f mm%s", m.frame,
                 e["mean"], e["median"], e["p95"], acc["one_frame"]["mean"],
                 f"; the head frame against the electrodes {hf['rotation_deg']:.2f} deg, {hf['offset_mm']:.1f} mm"
                 if hf else "")
    record = {"subject": subject, "bids_session": ses, "frame": m.frame, "description": m.description,
              "source": lc.source, "model": str(source) if lc.source == "network" else None,
              "registration": lc.registration,
              "reference_frame": int(m.poses.frames[m.poses.reference]), "frames": len(session.frames),
              "registered": int(m.poses.accepted.sum()), "fiducials_from": m.fiducials_from,
              "T_frame_M": m.T_frame_M.tolist(), "files": [str(p.relative_to(out.path)) for p in made],
              "seconds": {"predict": round(t1 - t0, 2), "register_fuse": round(t2 - t1, 2)}}
    if runtime is not None:
        record.update(runtime=runtime, runtime_reason=runtime_why)
    if offsets is not None:
        record["fiducial_correction"] = {"frames": offsets.n_frames, "dataset": str(lc.calibration_dataset_dir),
                                         "offsets_mm": {n: np.round(o, 3).tolist() for n, o in zip(FIDUCIALS, offsets.offsets)},
                                         "spread_mm": {n: round(float(v), 3) for n, v in zip(FIDUCIALS, offsets.spread_mm)}}
    art.write_summary(out.summary, record)
    print(f"eegexp localize: {len(m.names)} electrodes of sub-{subject} in the {m.frame} frame from "
          f"{m.poses.summary()} (predict {t1 - t0:.1f} s, {len(session.frames) / max(t1 - t0, 1e-9):.1f} frames/s; register "
          f"and fuse {t2 - t1:.1f} s) -> {out.path}")
    return out.summary


@hydra.main(version_base="1.3", config_path=CONF_PATH, config_name="config")
def app(cfg: DictConfig) -> None:
    run_stage("localize", run, cfg)


def main() -> None:
    run_app("localize", app)


if __name__ == "__main__":
    main()
