"""Rigid transforms, rotation vectors and pose sampling.

Conventions (docs/artifacts.md): a transform ``T_a_b`` is a 4x4 float64 array mapping points in
frame b to frame a (``p_a = T_a_b @ p_b``), so ``T_a_c = T_a_b @ T_b_c``. Lengths are mm.
Rotations on disk are rotation vectors (UR's ``rx, ry, rz``: axis times angle, radians,
angle in [0, pi]); in code they are matrices. All functions accept stacked inputs
(leading batch dimensions) unless noted.
"""

from __future__ import annotations

import numpy as np

from .errors import GeometryError


def _rotation():
    """scipy's Rotation, imported at first use: 0.3 s that the stages which never rotate (the report,
    the datasets) do not pay at start."""
    from scipy.spatial.transform import Rotation

    return Rotation


def make_T(R: np.ndarray | None = None, t: np.ndarray | None = None) -> np.ndarray:
    """Build 4x4 transforms from rotations (..., 3, 3) and translations (..., 3) in mm."""
    if R is None and t is None:
        return np.eye(4)
    R = np.eye(3) if R is None else np.asarray(R, dtype=float)
    t = np.zeros(3) if t is None else np.asarray(t, dtype=float)
    batch = np.broadcast_shapes(R.shape[:-2], t.shape[:-1])
    T = np.zeros(batch + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def inv(T: np.ndarray) -> np.ndarray:
    """Inverse of rigid transforms (..., 4, 4), using R^T (exact for rotations)."""
    T = np.asarray(T, dtype=float)
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    Rt = np.swapaxes(R, -1, -2)
    return make_T(Rt, -np.einsum("...ij,...j->...i", Rt, t))


def compose(*Ts: np.ndarray) -> np.ndarray:
    """``compose(T_a_b, T_b_c, ...) == T_a_b @ T_b_c @ ...`` (broadcasting over batches)."""
    if not Ts:
        return np.eye(4)
    out = np.asarray(Ts[0], dtype=float)
    for T in Ts[1:]:
        out = out @ np.asarray(T, dtype=float)
    return out


def transform_points(T_a_b: np.ndarray, points_b: np.ndarray) -> np.ndarray:
    """Map points (..., 3) in frame b to frame a. ``T_a_b`` is (4, 4) or batched like the points' leading dims."""
    T_a_b = np.asarray(T_a_b, dtype=float)
    p = np.asarray(points_b, dtype=float)
    if T_a_b.ndim == 2:
        return p @ T_a_b[:3, :3].T + T_a_b[:3, 3]
    return np.einsum("...ij,...nj->...ni", T_a_b[..., :3, :3], p) + T_a_b[..., None, :3, 3]


def rotvec_to_matrix(rotvec: np.ndarray) -> np.ndarray:
    """Rotation vectors (..., 3), radians, to rotation matrices (..., 3, 3)."""
    rv = np.array(rotvec, dtype=float)  # a copy: scipy refuses read-only buffers
    flat = rv.reshape(-1, 3)
    return _rotation().from_rotvec(flat).as_matrix().reshape(rv.shape[:-1] + (3, 3))


def matrix_to_rotvec(R: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) to rotation vectors (..., 3) with angle in [0, pi] (UR convention)."""
    R = np.array(R, dtype=float)
    flat = R.reshape(-1, 3, 3)
    return _rotation().from_matrix(flat).as_rotvec().reshape(R.shape[:-2] + (3,))


def pose_to_T(pose: np.ndarray) -> np.ndarray:
    """UR-style poses (..., 6) ``[x, y, z, rx, ry, rz]`` (mm, rad) to transforms (..., 4, 4)."""
    pose = np.asarray(pose, dtype=float)
    if pose.shape[-1] != 6:
        raise GeometryError(f"a pose needs 6 values [x, y, z, rx, ry, rz], got shape {pose.shape}")
    return make_T(rotvec_to_matrix(pose[..., 3:]), pose[..., :3])


def T_to_pose(T: np.ndarray) -> np.ndarray:
    """Transforms (..., 4, 4) to UR-style poses (..., 6) ``[x, y, z, rx, ry, rz]`` (mm, rad)."""
    T = np.asarray(T, dtype=float)
    return np.concatenate([T[..., :3, 3], matrix_to_rotvec(T[..., :3, :3])], axis=-1)


def rotation_angle_deg(R: np.ndarray) -> np.ndarray:
    """Angle (degrees) of rotation matrices (..., 3, 3), robust near 0 and 180 degrees."""
    R = np.asarray(R, dtype=float)
    # angle from the (sin, cos) pair: arccos alone loses precision near 0
    cos = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    skew = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1)
    sin = np.linalg.norm(skew, axis=-1) / 2.0
    return np.degrees(np.arctan2(sin, np.clip(cos, -1.0, 1.0)))


def pose_distance(T_a: np.ndarray, T_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance between poses: translation (mm, Euclidean) and rotation (degrees, angle of R_a^T R_b)."""
    T_a = np.asarray(T_a, dtype=float)
    T_b = np.asarray(T_b, dtype=float)
    dt = np.linalg.norm(T_a[..., :3, 3] - T_b[..., :3, 3], axis=-1)
    dR = np.swapaxes(T_a[..., :3, :3], -1, -2) @ T_b[..., :3, :3]
    return dt, rotation_angle_deg(dR)


def project_to_so3(M: np.ndarray) -> np.ndarray:
    """Nearest rotation (Frobenius norm) to a 3x3 matrix: SVD with det = +1."""
    U, _, Vt = np.linalg.svd(np.asarray(M, dtype=float))
    D = np.eye(3)
    D[2, 2] = np.sign(np.linalg.det(U @ Vt)) or 1.0
    return U @ D @ Vt


def check_transform(T: np.ndarray, name: str, atol: float = 1e-6) -> np.ndarray:
    """Validate a (4, 4) rigid transform; raise GeometryError naming it otherwise."""
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4):
        raise GeometryError(f"{name}: expected a 4x4 transform, got shape {T.shape}")
    if not np.all(np.isfinite(T)):
        raise GeometryError(f"{name}: contains non-finite values")
    R = T[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=atol) or np.linalg.det(R) < 0:
        raise GeometryError(f"{name}: rotation block is not a proper rotation")
    if not np.allclose(T[3], [0, 0, 0, 1]):
        raise GeometryError(f"{name}: last row must be [0, 0, 0, 1]")
    return T


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray) -> np.ndarray:
    """Pose ``T_world_cam`` of a camera at ``eye`` looking at ``target``.

    Optical frame: z forward (towards the target), x right, y down in the image.
    """
    eye = np.asarray(eye, dtype=float)
    z = np.asarray(target, dtype=float) - eye
    if np.linalg.norm(z) == 0:
        raise GeometryError("look_at: eye and target coincide")
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, dtype=float))
    if np.linalg.norm(x) < 1e-9:
        raise GeometryError("look_at: up vector is parallel to the viewing direction")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return make_T(np.stack([x, y, z], axis=1), eye)


def euler_xyz_to_matrix(angles_deg: np.ndarray) -> np.ndarray:
    """Intrinsic rotations about x, then y, then z (degrees) -> matrices: ``Rx(a) @ Ry(b) @ Rz(c)``."""
    a = np.asarray(angles_deg, dtype=float)
    return _rotation().from_euler("XYZ", a.reshape(-1, 3), degrees=True).as_matrix().reshape(a.shape[:-1] + (3, 3))


def orientation_deviation_deg(R_nominal: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Intrinsic XYZ angles (degrees) of ``R_nominal^T @ R``: the inverse of :func:`euler_xyz_to_matrix`."""
    rel = np.swapaxes(np.asarray(R_nominal, dtype=float), -1, -2) @ np.asarray(R, dtype=float)
    flat = rel.reshape(-1, 3, 3)
    return _rotation().from_matrix(flat).as_euler("XYZ", degrees=True).reshape(rel.shape[:-2] + (3,))


def sample_poses(
    rng: np.random.Generator,
    n: int,
    center: np.ndarray,
    size: np.ndarray,
    R_nominal: np.ndarray,
    limits_deg: np.ndarray,
) -> np.ndarray:
    """Sample ``n`` flange poses ``T_R_EF`` (n, 4, 4).

    Positions are uniform in the axis-aligned box ``center +- size / 2`` (mm, robot base R);
    orientations are ``R_nominal @ Rx(a) @ Ry(b) @ Rz(c)`` with each angle uniform in
    ``[-limit, +limit]`` (degrees, about the flange's own axes).
    """
    center = np.asarray(center, dtype=float)
    size = np.asarray(size, dtype=float)
    limits = np.asarray(limits_deg, dtype=float)
    pos = center + (rng.random((n, 3)) - 0.5) * size
    ang = (rng.random((n, 3)) * 2.0 - 1.0) * limits
    R = np.asarray(R_nominal, dtype=float) @ euler_xyz_to_matrix(ang)
    return make_T(R, pos)


def head_transform(nas: np.ndarray, lpa: np.ndarray, rpa: np.ndarray) -> np.ndarray:
    """``T_head_K``: MNE's head frame from three fiducials given in K (mm)."""
    nas, lpa, rpa = (np.asarray(p, dtype=float) for p in (nas, lpa, rpa))
    x = rpa - lpa
    if np.linalg.norm(x) < 1e-6:
        raise GeometryError("fiducials: LPA and RPA coincide")
    x /= np.linalg.norm(x)
    origin = lpa + ((nas - lpa) @ x) * x
    y = nas - origin
    if np.linalg.norm(y) < 1e-6:
        raise GeometryError("fiducials: the nasion lies on the LPA-RPA line")
    y /= np.linalg.norm(y)
    z = np.cross(x, y)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z])
    T[:3, 3] = -T[:3, :3] @ origin
    return T


def rigid_fit(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """``T_dst_src`` (4, 4): the rotation and translation that bring points ``src`` (N, 3) closest to ``dst``
    (N, 3) in the least-squares sense (Kabsch; N >= 3, not all on a line)."""
    src, dst = np.asarray(src, dtype=float), np.asarray(dst, dtype=float)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[0] < 3:
        raise GeometryError(f"rigid_fit: needs two (N >= 3, 3) point sets of one shape, got {src.shape}, {dst.shape}")
    cs, cd = src.mean(0), dst.mean(0)
    U, _, Vt = np.linalg.svd((src - cs).T @ (dst - cd))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    return make_T(R, cd - R @ cs)
