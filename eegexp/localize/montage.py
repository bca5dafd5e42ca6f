"""A subject's montage from many frames: each frame's predicted electrodes (and fiducials) registered
into one frame, fused, and put in the head frame.

:func:`localize` is the whole step on data: a session's frames and the per-frame predictions in, a
:class:`Montage` out. The head frame is MNE's (BIDS "CapTrak"): x from LPA through RPA, y through the
nasion perpendicular to x, z up, the origin on the LPA-RPA line; from the fused fiducials where the
predictions have them, else from fiducials given in the model frame (clicks on one frame); without
either the montage stays in K of the reference frame, and says so.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from ..core import geometry as geo
from ..core.data import FIDUCIALS, SessionFrames, electrode_index
from ..core.errors import ArtifactError
from .fiducials import FiducialOffsets, apply_offsets
from .fuse import Fused, fuse_views, on_surface, to_model_frame, triangulate
from .register import FramePoses, register_frames
from .settings import LocalizeSettings
from .snap import snap_session

log = logging.getLogger("eegexp.localize")


@dataclass
class Montage:
    """Electrode positions (N, 3; mm) in ``frame`` ("head" or "K": K of the reference frame), their
    uncertainty, the fiducials where known, and how they were found."""

    names: list[str]
    points: np.ndarray
    n_views: np.ndarray
    n_rejected: np.ndarray
    spread_mm: np.ndarray
    ci95_mm: np.ndarray
    frame: str
    fiducials: dict[str, np.ndarray] | None  # in ``frame``
    fiducials_from: str  # "predicted", "given" or "" (none)
    T_frame_M: np.ndarray  # the model frame M (K of the reference frame) into ``frame``
    poses: FramePoses
    views_M: np.ndarray  # (F, N + fiducials, 3) every view, in M (NaN: none)
    kept: np.ndarray  # (F, N + fiducials) the views the fusion kept
    fiducial_stats: dict[str, tuple] = field(default_factory=dict)  # fused fiducials: (n_views, n_rejected,
    #                                                                spread_mm, ci95_mm)
    points_from: str = "predicted by a network"  # what the views are

    @property
    def description(self) -> str:
        """How the positions were found and in which frame, as the files describe it."""
        ref = int(self.poses.frames[self.poses.reference])
        head = ("in MNE's head frame (CapTrak: x from LPA through RPA, y through the nasion, z up, origin on the "
                f"LPA-RPA line), its fiducials {self.fiducials_from}" if self.frame == "head" else
                f"in the depth camera frame K of frame {ref} (x right, y down, z along the optical axis): no fiducials, "
                "so no head frame")
        return (f"Electrodes {self.points_from} in each of {len(self.poses.frames)} RGB-D frames, "
                f"{self.poses.summary()} into frame {ref} ({self.poses.method}); per electrode the median of its "
                f"views, outliers beyond a robust residual cut rejected, the mean of the rest; {head}.")


def views_in_model(session: SessionFrames, points_K: np.ndarray, poses: FramePoses, s: LocalizeSettings,
                   electrodes: np.ndarray) -> np.ndarray:
    """Each registered frame's points (F, M, 3) in M; NaN where the frame was not registered or (views
    ``surface``) its depth does not show the point, for the ``electrodes`` (M,) bool: the fiducials are
    landmarks a network places whether the frame shows them or not (the ears, the nasion below the cap)."""
    use = np.isfinite(points_K).all(-1) & poses.accepted[:, None]
    if s.views == "surface":
        for j in np.flatnonzero(poses.accepted):
            seen = on_surface(points_K[j], session.load_depth(int(poses.frames[j])), session.camera.depth, s.surface_mm)
            use[j] &= seen | ~electrodes
    return to_model_frame(points_K, poses.T_M_K, use)


def check_views(names: list[str], fused: Fused, min_views: int, n_frames: int, where: str) -> None:
    """Every point named has at least ``min_views`` kept views; else one line naming them, with how many."""
    few = [(n, int(k)) for n, k in zip(names, fused.n_views) if k < min_views]
    if few:
        listed = ", ".join(f"{n} ({k} view{'s' if k != 1 else ''})" for n, k in few)
        raise ArtifactError(f"{where}: {listed} seen in fewer than localize.method.min_views={min_views} of the "
                            f"{n_frames} registered frames; capture more frames that show them")


def localize(session: SessionFrames, points_K: np.ndarray, names: list[str], s: LocalizeSettings,
             poses: FramePoses | None = None, seeds: np.ndarray | None = None,
             fiducials_K: dict[str, list[tuple[int, np.ndarray]]] | None = None, head: bool = True, workers: int = 1,
             progress: bool = True, where: str = "", points_from: str = "predicted by a network",
             snap: bool = False, fiducial_pixels: np.ndarray | None = None,
             fiducial_offsets: FiducialOffsets | None = None, blobs: list | None = None) -> Montage:
    """The montage of ``session`` from each frame's points ``points_K`` (F, len(names), 3; K of the frame, mm;
    NaN: none), in ``names``' order; those of :data:`FIDUCIALS` among them are the fiducials.

    ``poses``: the frames' poses in M known already (else registered from the images, ``seeds`` to start
    from); ``fiducials_K``: NAS, LPA, RPA marked in the session, each's marks (its frame, its point in K of that
    frame; several: their median in M), for points without them; ``head``: False keeps K.
    ``where`` names the session in messages, ``points_from`` says what the points are; ``snap``: a network's
    electrodes matched to the domes each frame shows (:mod:`.snap`, ``s.snap``) before they seed and fuse;
    ``fiducial_pixels`` (F, 3, 2): a 2D network's NAS, LPA, RPA pixels, triangulated from the registered
    frames' rays instead (the depth under a hidden landmark's pixel is another surface's);
    ``fiducial_offsets``: the network's mean error on its fiducials (:mod:`.fiducials`), added to the fused
    ones, the electrodes (in ``names``' order) fitted onto its reference; ``blobs``: each frame's light blobs
    around its predicted electrodes (:func:`.snap.frame_blobs`), found while the predictions were made, for
    the snap (else it reads the images again)."""
    where = where or session.name
    points_K = np.asarray(points_K, dtype=float)
    if points_K.shape[:2] != (len(session.frames), len(names)):
        raise ValueError(f"points_K {points_K.shape} does not match {len(session.frames)} frames x {len(names)} names")
    el = electrode_index(names)
    if snap and s.snap:
        fid = [i for i in range(len(names)) if i not in el]
        snapped, riders = snap_session(session, points_K[:, el], points_K[:, fid], s.snap_mm, s.crop_margin_mm,
                                       s.blob_whiteness, *map(int, s.blob_pixels), blobs=blobs)
        log.info("%s: %d of %d predicted electrodes matched to a dome they show", where,
                 int(np.isfinite(snapped).all(-1).sum()), int(np.isfinite(points_K[:, el]).all(-1).sum()))
        points_K = points_K.copy()
        points_K[:, el] = snapped
        points_K[:, fid] = riders  # the fiducials corrected as the frame's electrodes were
        points_from += ", matched to the electrode domes each frame shows"
    if poses is None:
        if len(session.frames) < s.min_frames:
            raise ArtifactError(f"{where}: {len(session.frames)} frame(s); a montage needs at least "
                                f"localize.method.min_frames={s.min_frames} registered frames")
        poses = register_frames(session, points_K[:, el], s, seeds, workers, progress, where)
    n_reg = int(poses.accepted.sum())
    if n_reg < s.min_frames:
        raise ArtifactError(f"{where}: {poses.summary()}; a montage needs at least localize.method.min_frames="
                            f"{s.min_frames} (frames without depth, or not overlapping the head)")
    views = views_in_model(session, points_K, poses, s, ~np.isin(names, FIDUCIALS))
    fused = fuse_views(views, s.inlier_k, s.inlier_min_mm)
    if fiducial_pixels is not None:
        fused = triangulate_fiducials(fused, session, poses, names, np.asarray(fiducial_pixels, dtype=float), s)
    check_views([names[i] for i in el], _take(fused, el), s.min_views, n_reg, where)
    have = [n for n in FIDUCIALS if n in names]
    fid_M, fid_from, fid_fused = None, "", False
    if head and len(have) == len(FIDUCIALS):
        idx = [names.index(n) for n in FIDUCIALS]
        check_views(list(FIDUCIALS), _take(fused, idx), s.min_views, n_reg, where)
        fid_M, fid_from, fid_fused = {n: fused.points[names.index(n)] for n in FIDUCIALS}, f"{points_from} and fused", True
        if fiducial_offsets is not None:
            moved = apply_offsets(fused.points[el], np.array([fid_M[n] for n in FIDUCIALS]), fiducial_offsets)
            fid_M = dict(zip(FIDUCIALS, moved))
            fid_from += (f", then corrected by the network's error on {fiducial_offsets.n_frames} held-out "
                         "labelled frames")
    elif head and fiducials_K is not None:
        fid_M, fid_from = carry_fiducials(poses, fiducials_K, where), marked_on(fiducials_K)
    if fid_M is not None:
        T = geo.head_transform(fid_M["NAS"], fid_M["LPA"], fid_M["RPA"])
        frame, fid = "head", {n: geo.transform_points(T, p) for n, p in fid_M.items()}
    else:
        T, frame, fid = np.eye(4), "K", None
        if head:
            log.warning("%s: no fiducials (NAS, LPA, RPA) predicted or given: the montage stays in K of frame %d",
                        where, int(poses.frames[poses.reference]))
    sub = _take(fused, el)
    return Montage([names[i] for i in el], geo.transform_points(T, sub.points), sub.n_views, sub.n_rejected,
                   sub.spread_mm, sub.ci95_mm, frame, fid, fid_from, T, poses, views, fused.kept,
                   {n: (int(fused.n_views[i]), int(fused.n_rejected[i]), float(fused.spread_mm[i]), float(fused.ci95_mm[i]))
                    for n in have for i in [names.index(n)]} if fid_fused else {}, points_from)


def triangulate_fiducials(fused: Fused, session: SessionFrames, poses: FramePoses, names: list[str], pixels: np.ndarray,
                          s: LocalizeSettings) -> Fused:
    """``fused`` with each fiducial of ``names`` replaced by the triangulation of its pixels (F, 3, 2) in the
    registered frames (:func:`.fuse.triangulate`)."""
    ok = np.flatnonzero(poses.accepted)
    T = poses.T_M_K[ok]
    points, n_views, n_rej = fused.points.copy(), fused.n_views.copy(), fused.n_rejected.copy()
    spread, ci = fused.spread_mm.copy(), fused.ci95_mm.copy()
    for k, n in enumerate(FIDUCIALS):
        if n not in names:
            continue
        i = names.index(n)
        ray = session.camera.depth.backproject_pixels(pixels[ok, k], np.ones(len(ok)))
        d = np.einsum("fij,fj->fi", T[:, :3, :3], ray / np.linalg.norm(ray, axis=1, keepdims=True))
        points[i], n_views[i], n_rej[i], spread[i], ci[i] = triangulate(T[:, :3, 3], d, s.inlier_k, s.inlier_min_mm)
    return Fused(points, n_views, n_rej, spread, ci, fused.kept)


def carry_fiducials(poses: FramePoses, marks: dict[str, list[tuple[int, np.ndarray]]], where: str) -> dict[str, np.ndarray]:
    """Fiducials marked in K of their frames, each mark carried into M by its frame's registration; a fiducial
    marked in several frames is their per-axis median (a mark on a frame not localized or not registered is
    left out, with a warning, while another is left)."""
    out = {}
    for n in FIDUCIALS:
        carried, lost = [], []
        for frame, p in marks[n]:
            hit = np.flatnonzero(poses.frames == int(frame))
            if not len(hit):
                lost.append(f"frame {frame}, which is not a frame localized")
            elif not poses.accepted[int(hit[0])]:
                lost.append(f"frame {frame}, whose registration failed ({poses.reason[int(hit[0])]})")
            else:
                carried.append(geo.transform_points(poses.T_M_K[int(hit[0])], np.asarray(p, dtype=float)))
        if not carried:
            raise ArtifactError(f"{where}: {n} was marked on {'; '.join(lost)}; mark it on another frame")
        if lost:
            log.warning("%s: %s's marks on %s are left out; %d kept", where, n, "; ".join(lost), len(carried))
        out[n] = np.median(np.array(carried), axis=0)
    return out


def marked_on(marks: dict[str, list[tuple[int, np.ndarray]]]) -> str:
    """Where the fiducials were marked, for the montage's record: "marked on frame 3", or each's frames."""
    frames = {n: [int(f) for f, _ in marks[n]] for n in FIDUCIALS}
    if len({tuple(f) for f in frames.values()}) == 1 and len(frames["NAS"]) == 1:
        return f"marked on frame {frames['NAS'][0]}"
    return "marked on frames " + ", ".join(f"{', '.join(map(str, f))} ({n})" for n, f in frames.items())


def _take(f: Fused, idx: list[int]) -> Fused:
    return Fused(f.points[idx], f.n_views[idx], f.n_rejected[idx], f.spread_mm[idx], f.ci95_mm[idx], f.kept[:, idx])
