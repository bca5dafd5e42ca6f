"""The frames of a session registered to each other from their depth and colour: no robot pose needed.

The model frame M is K of one reference frame of the session (the one whose predictions are most
complete, nearest the middle). Each frame's pose in M is seeded by its own predicted electrodes fitted
rigidly to the reference frame's (or, on a rig, by the flange poses), then refined by registering the
frame's cloud, cropped to a sphere around the head, to the reference frame's cloud: the point-to-plane
and colored ICP that the labels' refinement uses (:func:`eegexp.labels.registration.register_session`),
with its acceptance tests. Further rounds register every frame again to a TSDF fusion of the frames
registered so far, which sees the head from all sides where the reference frame sees one.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from ..core import geometry as geo
from ..core.data import SessionFrames
from ..core.errors import ArtifactError
from ..labels.registration import bounding_sphere, crop_cloud, fuse_model, model_from_frame, register_session
from ..labels.settings import FuseSettings, RefineSettings
from .settings import LocalizeSettings

log = logging.getLogger("eegexp.localize")


@dataclass(frozen=True)
class FramePoses:
    """Each frame's pose in the model frame M (K of ``frames[reference]``) and how it was found."""

    frames: np.ndarray  # (F,) frame ids
    T_M_K: np.ndarray  # (F, 4, 4); the seed where not accepted (NaN: no seed)
    accepted: np.ndarray  # (F,) bool
    reason: np.ndarray  # (F,) "" (registered), "no_seed" or a registration's reason (no_depth, fitness, ...)
    fitness: np.ndarray  # (F,)
    rmse_mm: np.ndarray  # (F,)
    reference: int  # index into frames: M is its K
    method: str  # how the poses were found, as a file describes it

    def summary(self) -> str:
        """'6 of 8 frames registered (fitness 1, no_seed 1)'."""
        bad = {r: int(np.sum(self.reason == r)) for r in sorted(set(self.reason.tolist()) - {""})}
        why = ", ".join(f"{r} {n}" for r, n in bad.items())
        return f"{int(self.accepted.sum())} of {len(self.frames)} frames registered" + (f" ({why})" if why else "")


def reference_index(points_K: np.ndarray) -> int:
    """The frame whose predictions (F, N, 3; NaN: none) are most complete, the one nearest the middle of them."""
    n = np.isfinite(points_K).all(-1).sum(1)
    best = np.flatnonzero(n == n.max())
    return int(best[np.argmin(np.abs(best - (len(points_K) - 1) / 2.0))])


def seed_poses(points_K: np.ndarray, ref: int, trim: float = 0.75) -> np.ndarray:
    """``T_M_K`` (F, 4, 4) of each frame from its predicted electrodes fitted rigidly to the reference frame's:
    a least-squares fit over the electrodes both have, then again over the ``trim`` share that fits best
    (a badly predicted electrode does not tilt the seed). NaN where fewer than 3 are shared."""
    out = np.full((len(points_K), 4, 4), np.nan)
    dst = points_K[ref]
    for j, src in enumerate(points_K):
        both = np.isfinite(src).all(1) & np.isfinite(dst).all(1)
        if both.sum() < 3:
            continue
        T = geo.rigid_fit(src[both], dst[both])
        if both.sum() >= 5:
            r = np.linalg.norm(geo.transform_points(T, src[both]) - dst[both], axis=1)
            keep = r <= np.quantile(r, trim)
            if keep.sum() >= 3:
                T = geo.rigid_fit(src[both][keep], dst[both][keep])
        out[j] = T
    return out


def refine_settings(s: LocalizeSettings) -> RefineSettings:
    """The labels' registration settings that ``s`` asks for."""
    return RefineSettings(method="colored" if s.colored else "icp", model="reference", voxel_mm=s.voxel_mm,
                          crop_margin_mm=s.crop_margin_mm, max_correspondence_mm=s.max_correspondence_mm,
                          robust_k_mm=s.robust_k_mm, max_iterations=s.max_iterations,
                          colored_max_correspondence_mm=s.colored_max_correspondence_mm,
                          lambda_geometric=s.lambda_geometric, min_points=s.min_points, min_fitness=s.min_fitness,
                          min_coverage=s.min_coverage, max_rmse_mm=s.max_rmse_mm,
                          max_correction_mm=s.max_correction_mm, max_correction_deg=s.max_correction_deg)


def register_frames(session: SessionFrames, points_K: np.ndarray, s: LocalizeSettings, seeds: np.ndarray | None = None,
                    workers: int = 1, progress: bool = True, where: str = "") -> FramePoses:
    """Every frame of ``session`` registered into K of its reference frame.

    ``points_K`` (F, N, 3): each frame's electrodes as predicted (K of that frame, mm; NaN: none), which
    seed the poses and centre the crops; ``seeds`` (F, 4, 4) ``T_M_K`` to start from instead (the flange
    poses carried by the calibration), in M = K of the reference frame. ``where`` names the session in messages."""
    where = where or session.name
    frames = session.frames
    ref = reference_index(points_K)
    T_seed = seed_poses(points_K, ref) if seeds is None else np.asarray(seeds, dtype=float)
    el_M = points_K[ref][np.isfinite(points_K[ref]).all(1)]
    if len(el_M) < 3:
        raise ArtifactError(f"{where}: frame {int(frames[ref])}, the reference, has fewer than 3 electrodes predicted")
    center, radius = bounding_sphere(el_M, s.crop_margin_mm)
    rs = refine_settings(s)
    depth = session.load_depth(int(frames[ref]))
    n = len(crop_cloud(depth, session.camera, center, radius)[0])
    if n < s.min_points:
        raise ArtifactError(f"{where}: no depth around the head in frame {int(frames[ref])}, the reference "
                            f"({n} points, localize.method.min_points={s.min_points})")
    model = model_from_frame(depth, session.load_color(int(frames[ref])), session.camera, np.eye(4), center, radius,
                             s.voxel_mm)
    seeded = np.isfinite(T_seed).all((1, 2))
    idx = np.flatnonzero(seeded)
    T = T_seed.copy()
    regs = []
    for r in range(int(s.rounds)):
        regs = register_session(session, frames[idx], T[idx], el_M, model, rs, workers, progress,
                                desc=f"localize: register, round {r + 1}")
        T[idx] = [g.T_EF_K for g in regs]
        ok = np.array([g.accepted for g in regs])
        log.info("%s: round %d, %d of %d frames registered to the %s", session.name, r + 1, ok.sum(), len(frames),
                 model.kind)
        if r + 1 < int(s.rounds) and ok.sum() >= 2:
            good = idx[ok]
            centers = geo.transform_points(geo.inv(T[good]), np.broadcast_to(el_M, (len(good),) + el_M.shape)).mean(1)
            f = FuseSettings(frames=len(good), voxel_mm=s.fuse_voxel_mm, sdf_trunc_mm=s.sdf_trunc_mm, rounds=1,
                             model_voxel_mm=s.voxel_mm)

            def data(j, good=good):  # the colour only where colored ICP reads the fusion's
                f = int(frames[good[j]])
                return session.load_depth(f), session.load_color(f) if s.colored else None

            model = fuse_model(data, T[good], centers, radius, session.camera, f)
            T[idx[~ok]] = T_seed[idx[~ok]]  # the rejected ones start again from their seed
    reason = np.full(len(frames), "no_seed", dtype=object)
    fitness, rmse = np.full(len(frames), np.nan), np.full(len(frames), np.nan)
    for j, g in zip(idx, regs):
        reason[j], fitness[j], rmse[j] = g.reason, g.fitness, g.rmse_mm
    how = ("flange poses" if seeds is not None else "each frame's predicted electrodes") + \
        f", then {'colored ' if s.colored else ''}ICP of the depth ({int(s.rounds)} round{'s' if s.rounds > 1 else ''})"
    return FramePoses(frames.copy(), T, reason == "", reason.astype(str), fitness, rmse, ref, how)


def given_poses(frames: np.ndarray, T_M_K: np.ndarray, ref: int, method: str) -> FramePoses:
    """Poses known already (the simulator's truth, a tracker): every frame accepted."""
    n = len(frames)
    return FramePoses(np.asarray(frames).copy(), np.asarray(T_M_K, dtype=float), np.ones(n, bool), np.full(n, ""),
                      np.full(n, np.nan), np.full(n, np.nan), int(ref), method)
