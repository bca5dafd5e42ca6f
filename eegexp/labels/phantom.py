"""A model of the phantom and its electrodes from a session's frames, in the model frame M: EF as the
calibration sees it at the reference frame (where eq. (1) puts the clicks).

The model is the reference frame's cropped cloud, or (``RefineSettings.model`` fused) a TSDF of training
frames fused at eq. (2)'s poses registered to the reference cloud, then registered to the fusion and fused
again (``FuseSettings.rounds``). Electrodes marked in frames of their own enter the model through their
frame's registration. ``electrodes="views"`` finds each electrode again in its most face-on frames
(:mod:`.views`) and, on a fused model, at its dome's apex. The accepted registrations are kept: they solve
the camera pose again (:func:`.registration.solve_T_R_K`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from ..core import geometry as geo
from ..core.data import PhantomModel, SessionFrames
from ..core.errors import ArtifactError
from .registration import bounding_sphere, fuse_model, model_from_frame, register_session
from .settings import FuseSettings, RefineSettings, ViewSettings
from .transfer import Reference
from .views import estimate_electrodes, scalp_normals, select_views, snap_to_domes

log = logging.getLogger("eegexp.phantom")


@dataclass
class Phantom:
    """The phantom's model and its electrodes (N, 3) in M (mm), with how each was found."""

    model: PhantomModel
    T_EF_K_ref: np.ndarray  # the reference frame's eq. (2) pose: K of that frame to M
    clicks_M: np.ndarray  # each electrode where its click puts it
    normals_M: np.ndarray
    points_M: np.ndarray  # the estimate: the clicks, or from many views
    n_views: np.ndarray  # (N,) views each estimate combines (0: the click)
    spread_mm: np.ndarray  # (N,) their spread (NaN: none)
    dome_mm: np.ndarray  # (N,) the dome's height where snapped (NaN: not snapped)
    carried_by: np.ndarray  # (N,) "reference frame", "registration" or "calibration"
    frames: dict[str, list[int]] = field(default_factory=dict)  # the frames fused and the views
    solved: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)  # (T_R_EF, T_M_K) accepted
    fiducials: dict[str, dict] = field(default_factory=dict)  # fused from marks in many frames (fuse_fiducial_marks)
    view_normals_M: np.ndarray | None = None  # (N, 3) with views: the normals the views were chosen by
    view_min_cos: np.ndarray | None = None  # (N,) and how face-on they had to be (views.view_min_cos)


def fuse_fiducial_marks(marks: list[tuple[str, int, np.ndarray]], T_M_K_of: dict[int, np.ndarray]) -> dict[str, dict]:
    """Each fiducial from its marks (name, frame, point in K of that frame) carried into M by their frames'
    poses ``T_M_K_of`` (a mark in a frame without one is left out): the per-axis median ``point`` (M, mm),
    ``n_views`` marks, ``spread_mm`` (their median distance from it) and the ``frames`` used. A median, so
    that one slipped click among three or more does not move it."""
    out: dict[str, dict] = {}
    for name in dict.fromkeys(n for n, _, _ in marks):
        used = [(fr, geo.transform_points(T_M_K_of[fr], p)) for n, fr, p in marks if n == name and fr in T_M_K_of]
        if not used:
            continue
        pts = np.array([p for _, p in used])
        med = np.median(pts, axis=0)
        out[name] = {"point": med, "n_views": len(used), "spread_mm": float(np.median(np.linalg.norm(pts - med, axis=1))),
                     "frames": [int(fr) for fr, _ in used]}
    return out


def build_phantom(session: SessionFrames, T_R_K: np.ndarray, ref: Reference, T_R_EF_ref: np.ndarray,
                  s: RefineSettings, f: FuseSettings, electrodes: str, v: ViewSettings,
                  electrode_radius_mm: float, electrode_height_mm: float, workers: int = 1,
                  progress: bool = True, where: str = "reference",
                  fiducial_marks: list[tuple[str, int, np.ndarray]] | None = None) -> Phantom:
    """The phantom of ``session`` (the reference annotation's), registering with ``s`` (its method must
    not be none). ``where`` names the reference annotation in messages. ``fiducial_marks`` (name, frame,
    point in K of that frame): the fiducials marked in more frames than the reference frame, each carried
    into M by its frame's registered pose (the reference frame's by eq. (1), the model's anchor) and fused
    (:func:`fuse_fiducial_marks`); None or marks in the reference frame alone: no fused fiducials."""
    T_EF_K_ref = geo.inv(T_R_EF_ref) @ T_R_K
    el_M = geo.transform_points(T_EF_K_ref, ref.points_K)
    n_M = ref.normals_K @ T_EF_K_ref[:3, :3].T
    if not np.isfinite(n_M).all():
        raise ArtifactError(f"{where}: an electrode without a surface normal; the phantom needs them all")
    center, radius = bounding_sphere(ref.points_K, s.crop_margin_mm)
    model = model_from_frame(session.load_depth(ref.frame), session.load_color(ref.frame), session.camera,
                             T_EF_K_ref, center, radius, float(f.model_voxel_mm))
    all_frames, T_R_EF = session.frames, session.T_R_EF
    T_init = geo.inv(T_R_EF) @ T_R_K  # eq. (2): T_M_K of every frame
    record_frames: dict[str, list[int]] = {"fused": [], "views": []}
    solved: list[tuple[np.ndarray, np.ndarray]] = []

    def data(fr):
        return lambda j: (session.load_depth(int(fr[j])), session.load_color(int(fr[j])))

    if s.model == "fused":
        idx = np.unique(np.linspace(0, len(all_frames) - 1, min(int(f.frames), len(all_frames))).astype(int))
        fr = all_frames[idx]
        for r in range(int(f.rounds)):
            regs = register_session(session, fr, T_init[idx], el_M, model, s, workers, progress,
                                    desc=f"phantom: fuse, round {r + 1}")
            T = np.array([g.T_EF_K for g in regs])
            centers = geo.transform_points(geo.inv(T), np.broadcast_to(el_M, (len(T),) + el_M.shape)).mean(1)
            model = fuse_model(data(fr), T, centers, radius, session.camera, f)
            log.info("fused %d frames (%d registered), round %d: %d points", len(fr), sum(g.accepted for g in regs),
                     r + 1, len(model.points))
        solved += [(T_R_EF[i], g.T_EF_K) for i, g in zip(idx, regs) if g.accepted]
        record_frames["fused"] = [int(x) for x in fr]
    clicks_M = el_M.copy()
    carried = np.array(["calibration" if fr != ref.frame else "reference frame" for fr in ref.frames], dtype=object)
    if ref.marked_K is not None:
        # a reference that spans frames: each electrode into the model frame through its own frame's
        # registered pose, not through the calibration and the robot (their error at that pose is what
        # the registration removes from every other frame's labels)
        own = np.flatnonzero(ref.frames != ref.frame)
        fr = np.unique(ref.frames[own])
        position = {int(x): j for j, x in enumerate(all_frames)}
        idx = np.array([position[int(x)] for x in fr])
        regs = register_session(session, fr, T_init[idx], el_M, model, s, workers, progress,
                                desc="phantom: the marked frames")
        T_of = {int(x): g.T_EF_K for x, g in zip(fr, regs) if g.accepted}
        for i in own:
            T = T_of.get(int(ref.frames[i]))
            if T is not None:
                clicks_M[i] = geo.transform_points(T, ref.marked_K[i])
                n_M[i] = T[:3, :3] @ ref.marked_normals_K[i]
                carried[i] = "registration"
        log.info("%d of %d electrodes marked in other frames carried by their frames' registrations",
                 int(np.sum(carried == "registration")), len(own))
    fiducials: dict[str, dict] = {}
    other = sorted({int(fr) for _, fr, _ in fiducial_marks or [] if int(fr) != int(ref.frame)})
    if other:
        position = {int(x): j for j, x in enumerate(all_frames)}
        unknown = [fr for fr in other if fr not in position]
        if unknown:
            raise ArtifactError(f"{where}: fiducial_views: frame(s) {unknown} are not in session {session.name}")
        fr = np.array(other)
        regs = register_session(session, fr, T_init[[position[x] for x in other]], el_M, model, s, workers, progress,
                                desc="phantom: the fiducials' frames")
        T_of = {int(x): g.T_EF_K for x, g in zip(fr, regs) if g.accepted}
        T_of[int(ref.frame)] = T_EF_K_ref
        fiducials = fuse_fiducial_marks(fiducial_marks, T_of)
        log.info("the fiducials from %d marked frames (%d registered): %s", len(other), len(T_of) - 1,
                 ", ".join(f"{k} {d['n_views']} views, spread {d['spread_mm']:.2f} mm" for k, d in fiducials.items()))
    n = len(ref.names)
    points, n_views, spread = clicks_M, np.zeros(n, int), np.full(n, np.nan)
    dome = np.full(n, np.nan)
    n_v = least = None
    if electrodes == "views":
        # which frames face each electrode: by the fused surface's normal under its click where there is one
        n_v = scalp_normals(model.points, clicks_M, n_M, electrode_radius_mm) if s.model == "fused" else n_M
        idx, least = select_views(T_init, clicks_M, n_v, v)
        fr = all_frames[idx]
        regs = register_session(session, fr, T_init[idx], clicks_M, model, s, workers, progress, desc="phantom: views")
        ok = np.array([g.accepted for g in regs], bool)
        est = estimate_electrodes(data(fr[ok]), np.array([g.T_EF_K for g in regs])[ok], clicks_M, n_v, session.camera,
                                  radius, v, least)
        points, n_views, spread = est["points_EF"], est["n_views"], est["spread_mm"]
        if v.snap and s.model == "fused":
            points, dome = snap_to_domes(model.points, points, n_v, electrode_radius_mm, electrode_height_mm)
        solved += [(T_R_EF[i], g.T_EF_K) for i, g in zip(idx, regs) if g.accepted]
        record_frames["views"] = [int(x) for x in fr]
    return Phantom(model, T_EF_K_ref, clicks_M, n_M, points, n_views, spread, dome, carried, record_frames, solved,
                   fiducials, n_v, least)
