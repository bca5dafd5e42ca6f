"""A network's fiducials corrected by what it gets wrong about them on frames whose labels are known.

The nasion and the ears lie far from a cap's electrodes and, at the ears, outside the crop the network
sees: a network trained briefly places them off in the same direction in every frame (a learn-scale
DenseNet121: 6-8 mm, most of it along the head's vertical), and fusing more views does not take that
away. Its mean error is measured on held-out frames of its training session, where the generated
labels are known: each frame's predicted electrodes are fitted rigidly onto the frame's labelled ones,
and what the fiducials, carried by that fit, miss of their labels is expressed in one frame of the
constellation (the first frame's labelled electrodes), the median over the frames. A montage then adds
it, turned to the fused electrodes.

A 2D network's fiducials are pixels, triangulated from the registered frames' rays (the depth under a
hidden ear is another surface's): on the held-out frames each fiducial's predicted pixel gives a ray in
the frame's camera, and the point the rays aim at is taken to be the label less one offset in the
constellation's frame, found by least squares over the rays' distances from it (:func:`learn_ray_offsets`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core import geometry as geo


@dataclass(frozen=True)
class FiducialOffsets:
    """What a network's fiducials lack (``offsets``, (3, 3): NAS, LPA, RPA, mm) in the frame of the
    electrode constellation ``reference`` (E, 3), measured on ``n_frames`` frames; ``spread_mm`` (3,): the
    RMS distance of the frames' errors from the offsets."""

    reference: np.ndarray
    offsets: np.ndarray
    spread_mm: np.ndarray
    n_frames: int


def learn_offsets(predicted: np.ndarray, labels: np.ndarray, electrodes: list[int], fiducials: list[int]
                  ) -> FiducialOffsets:
    """The offsets from frames (F, N, 3; K of each) the network predicted and their labels (F, N, 3): the
    indices of the electrodes (at least 3) and of NAS, LPA, RPA among the N. A frame with a point that is
    not finite is left out; none left: a ValueError."""
    P, Y = np.asarray(predicted, dtype=float), np.asarray(labels, dtype=float)
    use = np.isfinite(P[:, electrodes + fiducials]).all((1, 2)) & np.isfinite(Y[:, electrodes + fiducials]).all((1, 2))
    if not use.any():
        raise ValueError("no frame with every electrode and fiducial predicted and labelled")
    P, Y = P[use], Y[use]
    reference = Y[0, electrodes]
    errors = []
    for p, y in zip(P, Y):
        carried = geo.transform_points(geo.rigid_fit(p[electrodes], y[electrodes]), p[fiducials])
        R = geo.rigid_fit(y[electrodes], reference)[:3, :3]  # this frame's constellation onto the reference's
        errors.append((y[fiducials] - carried) @ R.T)
    errors = np.stack(errors)
    offsets = np.median(errors, axis=0)
    spread = np.sqrt(np.mean(np.sum((errors - offsets) ** 2, axis=-1), axis=0))
    return FiducialOffsets(reference, offsets, spread, int(len(errors)))


def learn_ray_offsets(rays: np.ndarray, labels: np.ndarray, electrodes: list[int], fiducials: list[int]
                      ) -> FiducialOffsets:
    """The offsets of a 2D network from frames' rays (F, 3, 3: the directions in K of each frame through its
    predicted NAS, LPA, RPA pixels, from the camera's centre) and their labels (F, N, 3; the indices of the
    electrodes, at least 3, and of NAS, LPA, RPA among the N). Each fiducial's rays are to pass through its
    label less the offset ``o``, turned into the frame: ``P_j (y_j - R_j^T o) = 0`` with ``P_j`` the
    projection across ray ``j`` and ``R_j`` the frame's constellation onto the reference's; solved by
    least squares, then again without the frames whose ray misses by more than 3 robust deviations (at
    least 1 mm). The frames' views span a few tens of degrees, which pins an offset across the rays but
    hardly along them: directions whose singular value is under half the largest are left at zero (the
    minimum-norm solution; on the learn-scale 2D network the full solution put NAS and RPA 32-43 mm off
    along the view and the montage's head frame 14 degrees off). ``spread_mm``: the kept rays' RMS
    distance from their aimed points. A frame with a point that is not finite is left out; fewer than 3
    left: a ValueError."""
    D, Y = np.asarray(rays, dtype=float), np.asarray(labels, dtype=float)
    use = np.isfinite(D).all((1, 2)) & np.isfinite(Y[:, electrodes + fiducials]).all((1, 2))
    if use.sum() < 3:
        raise ValueError(f"{int(use.sum())} frame(s) with every fiducial's ray and label: the offsets need 3")
    D, Y = D[use], Y[use]
    D = D / np.linalg.norm(D, axis=-1, keepdims=True)
    reference = Y[0, electrodes]
    R = np.stack([geo.rigid_fit(y[electrodes], reference)[:3, :3] for y in Y])  # K of each frame onto the reference
    offsets, spread = np.zeros((len(fiducials), 3)), np.zeros(len(fiducials))
    kept = len(Y)
    for k, fi in enumerate(fiducials):
        P = np.eye(3) - D[:, k, :, None] * D[:, k, None, :]  # (F, 3, 3): across each ray
        A, b = P @ R.transpose(0, 2, 1), np.einsum("fij,fj->fi", P, Y[:, fi])
        keep = np.ones(len(Y), dtype=bool)
        for _ in range(2):
            o = np.linalg.lstsq(A[keep].reshape(-1, 3), b[keep].reshape(-1), rcond=0.5)[0]
            miss = np.linalg.norm(np.einsum("fij,j->fi", A, o) - b, axis=1)
            med = np.median(miss[keep])
            keep = miss <= max(med + 3 * 1.4826 * np.median(np.abs(miss[keep] - med)), 1.0)
        offsets[k], spread[k] = o, np.sqrt(np.mean(miss[keep] ** 2))
        kept = min(kept, int(keep.sum()))
    return FiducialOffsets(reference, offsets, spread, kept)


def apply_offsets(electrodes_M: np.ndarray, fiducials_M: np.ndarray, offsets: FiducialOffsets) -> np.ndarray:
    """The fiducials (3, 3; NAS, LPA, RPA in M) with the offsets added, turned from the reference
    constellation's frame into M by the fused electrodes (E, 3; M, in the reference's order; NaN: unseen,
    left out of the fit)."""
    E = np.asarray(electrodes_M, dtype=float)
    ok = np.isfinite(E).all(1)
    if ok.sum() < 3:
        raise ValueError(f"{int(ok.sum())} fused electrodes: a rigid fit onto the reference needs 3")
    R = geo.rigid_fit(E[ok], offsets.reference[ok])[:3, :3]  # M onto the reference's frame
    return np.asarray(fiducials_M, dtype=float) + offsets.offsets @ R
