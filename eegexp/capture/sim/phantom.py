"""Objects the simulated camera sees: the head phantom with its EEG cap, and the checkerboard.

The head is the fsaverage scalp surface that MNE ships, in its own frame ``H`` (fsaverage
surface RAS: x right, y anterior, z superior; mm), at its own size or (``rig.sim.scene.head``)
scaled per axis about the head's centre to a given cranial length and breadth, plus a
smooth random deformation along the normal. Electrodes are small domes at real 10-20 positions
(an MNE standard montage, scaled with the head and projected onto its scalp). The checkerboard lives in
``CB``: origin at the first inner corner, x along a row of corners, y along a column,
z into the board (its printed side faces -z), the layout OpenCV's object points use.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from functools import lru_cache

import mne
import numpy as np
import open3d as o3d

from ...artifacts.annotations import FIDUCIALS
from ...core.errors import ConfigError

PART_SCALP, PART_CAP, PART_BOARD_BLACK, PART_BOARD_WHITE = 0, 1, 2, 3
PART_ELECTRODE0 = 10  # electrode i has part id PART_ELECTRODE0 + i


@dataclass
class SceneMesh:
    """A triangle mesh in its object frame (mm) with per-vertex normals and per-triangle albedo."""

    vertices: np.ndarray  # (V, 3) float64
    triangles: np.ndarray  # (T, 3) int32
    normals: np.ndarray  # (V, 3) unit
    albedo: np.ndarray  # (T, 3) float32 in [0, 1]
    part: np.ndarray  # (T,) int32, PART_* ids
    meta: dict = field(default_factory=dict)

    @staticmethod
    def concat(meshes: list[SceneMesh]) -> SceneMesh:
        offsets = np.cumsum([0] + [len(m.vertices) for m in meshes[:-1]])
        return SceneMesh(
            vertices=np.concatenate([m.vertices for m in meshes]),
            triangles=np.concatenate([m.triangles + o for m, o in zip(meshes, offsets)]).astype(np.int32),
            normals=np.concatenate([m.normals for m in meshes]),
            albedo=np.concatenate([m.albedo for m in meshes]).astype(np.float32),
            part=np.concatenate([m.part for m in meshes]).astype(np.int32),
        )


def _albedo(rgb: list[int] | tuple[int, ...], n: int) -> np.ndarray:
    return np.tile(np.asarray(rgb, dtype=np.float32) / 255.0, (n, 1))


@lru_cache(maxsize=4)
def _fsaverage_scalp(subdivisions: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """fsaverage scalp (mm), Loop-subdivided for a smooth render: vertices, triangles, vertex normals."""
    path = os.path.join(os.path.dirname(mne.__file__), "data", "fsaverage", "fsaverage-head.fif")
    surf = mne.read_bem_surfaces(path, verbose=False)[0]
    mesh = o3d.geometry.TriangleMesh(
        o3d.utility.Vector3dVector(surf["rr"] * 1000.0), o3d.utility.Vector3iVector(surf["tris"])
    )
    if subdivisions > 0:
        mesh = mesh.subdivide_loop(number_of_iterations=subdivisions)
    mesh.compute_vertex_normals()
    v = np.asarray(mesh.vertices)
    t = np.asarray(mesh.triangles).astype(np.int32)
    n = np.asarray(mesh.vertex_normals)
    # MNE's outer-skin triangles wind so that normals point outwards; enforce it all the same
    if np.mean(np.sum((v - v.mean(0)) * n, axis=1)) < 0:
        n = -n
        t = t[:, ::-1].copy()
    return v, t, n


# The cranium's extents of fsaverage's scalp, measured above the plane through Fpz, T7, T8 and Oz
# (where the cap ends; ``head_extents``): what ``rig.sim.scene.head`` lengths and breadths scale from.
CENTRE_NAMES = ["Fpz", "T7", "T8", "Oz", "Cz", "Fz", "Pz", "C3", "C4"]  # the head's centre: a sphere fitted to these


def head_scale(head_cfg, extents: np.ndarray) -> np.ndarray | None:
    """Per-axis scale (x, y, z of H) that gives the configured cranial breadth (x) and length (y);
    the height (z) by ``height_scale`` or else the mean of the two. None: fsaverage's own size."""
    if head_cfg is None or (head_cfg.length_mm is None and head_cfg.breadth_mm is None
                            and head_cfg.height_scale is None):
        return None
    sx = 1.0 if head_cfg.breadth_mm is None else float(head_cfg.breadth_mm) / extents[0]
    sy = 1.0 if head_cfg.length_mm is None else float(head_cfg.length_mm) / extents[1]
    sz = 0.5 * (sx + sy) if head_cfg.height_scale is None else float(head_cfg.height_scale)
    return np.array([sx, sy, sz])


def smooth_bumps(v: np.ndarray, amplitude_mm: float, width_mm: float, seed: int, n_bumps: int = 24) -> np.ndarray:
    """A smooth random field on the points ``v`` (mm): a sum of Gaussian bumps of width ``width_mm``
    centred on random points of ``v`` with normal weights, scaled so its largest magnitude is
    ``amplitude_mm``. Seeded: one seed, one head."""
    rng = np.random.default_rng([int(seed), 18])
    centres = v[rng.choice(len(v), size=min(n_bumps, len(v)), replace=False)]
    w = rng.standard_normal(len(centres))
    d2 = ((v[:, None, :] - centres[None]) ** 2).sum(-1)
    field = np.exp(-d2 / (2.0 * width_mm**2)) @ w
    return field * (amplitude_mm / np.abs(field).max())


def shaped_scalp(head_cfg, subdivisions: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    """The phantom's scalp: fsaverage's, scaled about the head's centre by :func:`head_scale` and
    deformed by :func:`smooth_bumps` along its normals (before the subdivision, which smooths it).
    Returns vertices, triangles, normals, the centre and the scale (None: fsaverage unchanged)."""
    center, _ = _fit_sphere(montage_positions("fsaverage_1010", CENTRE_NAMES))
    amplitude = 0.0 if head_cfg is None else float(head_cfg.deformation_mm)
    scale = head_scale(head_cfg, head_extents())
    if scale is None and amplitude == 0.0:
        return (*_fsaverage_scalp(subdivisions), center, None)  # the paper's phantom, bit for bit
    v, t, n = _fsaverage_scalp(0)
    v = center + (v - center) * (1.0 if scale is None else scale)
    if amplitude > 0.0:
        n = n / (1.0 if scale is None else scale)  # normals of the scaled surface: the inverse transpose
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        v = v + smooth_bumps(v, amplitude, float(head_cfg.deformation_width_mm), int(head_cfg.deformation_seed))[:, None] * n
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v), o3d.utility.Vector3iVector(t))
    if subdivisions > 0:
        mesh = mesh.subdivide_loop(number_of_iterations=subdivisions)
    mesh.compute_vertex_normals()
    v, t, n = np.asarray(mesh.vertices), np.asarray(mesh.triangles).astype(np.int32), np.asarray(mesh.vertex_normals)
    if np.mean(np.sum((v - v.mean(0)) * n, axis=1)) < 0:
        n, t = -n, t[:, ::-1].copy()
    return v, t, n, center, (np.ones(3) if scale is None else scale)


@lru_cache(maxsize=1)
def head_extents() -> np.ndarray:
    """fsaverage's cranium (x breadth, y length, z height above the Fpz-T7-T8-Oz plane), mm."""
    v, t, n = _fsaverage_scalp(0)
    center, _ = _fit_sphere(montage_positions("fsaverage_1010", CENTRE_NAMES))
    ring, _ = _project_onto_surface(v, t, n, center, montage_positions("fsaverage_1010", ["Fpz", "T7", "T8", "Oz", "Cz"]))
    c0, up = _cap_plane(ring)
    h = (v - c0) @ up
    above = v[h > 0]
    return np.array([*(above.max(0) - above.min(0))[:2], h.max()])


def _cap_plane(ring: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The plane through Fpz, T7, T8, Oz (the first four of ``ring``; the fifth, Cz, says which side
    is up): a point and the upward unit normal."""
    c0 = ring[:4].mean(0)
    _, _, Vt = np.linalg.svd(ring[:4] - c0)
    return c0, (Vt[2] if Vt[2] @ (ring[4] - c0) > 0 else -Vt[2])


def montage_positions(montage: str, names: list[str]) -> np.ndarray:
    """Positions (N, 3) in mm of the named channels of an MNE standard montage."""
    try:
        m = mne.channels.make_standard_montage(montage)
    except ValueError:
        raise ConfigError(f"eeg_cap.montage: unknown MNE montage {montage!r}") from None
    pos = m.get_positions()["ch_pos"]
    missing = [n for n in names if n not in pos]
    if missing:
        raise ConfigError(f"eeg_cap.electrodes: {missing} not in montage {montage!r}")
    return np.array([pos[n] for n in names]) * 1000.0


def _fit_sphere(p: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares sphere through points: |p|^2 = 2 c.p + (r^2 - |c|^2)."""
    A = np.c_[2.0 * p, np.ones(len(p))]
    sol, *_ = np.linalg.lstsq(A, np.sum(p * p, axis=1), rcond=None)
    c = sol[:3]
    return c, float(np.sqrt(sol[3] + c @ c))


def _project_onto_surface(v, t, n, center, points):
    """Cast rays from ``center`` through ``points``; return the scalp hits and interpolated normals."""
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(v.astype(np.float32)), o3d.core.Tensor(t.astype(np.uint32)))
    d = points - center
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    rays = np.c_[np.tile(center, (len(points), 1)), d].astype(np.float32)
    hit = scene.cast_rays(o3d.core.Tensor(rays))
    th = hit["t_hit"].numpy().astype(float)
    if not np.all(np.isfinite(th)):
        raise ConfigError("eeg_cap.electrodes: a montage position does not project onto the scalp")
    prim = hit["primitive_ids"].numpy()
    uv = hit["primitive_uvs"].numpy().astype(float)
    w = np.c_[1.0 - uv.sum(1), uv]
    nrm = np.einsum("nk,nkj->nj", w, n[t[prim]])
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    return center + th[:, None] * d, nrm


def _dome(base: np.ndarray, normal: np.ndarray, radius: float, height: float, rings: int = 5, segments: int = 24):
    """A spherical-cap electrode on the scalp with a short skirt that sinks into the surface.

    Returns vertices, triangles, normals and the apex (the electrode's visible centre).
    """
    Rs = (radius**2 + height**2) / (2.0 * height)
    theta_max = np.arcsin(min(1.0, radius / Rs))
    # local frame: z along the scalp normal
    z = normal / np.linalg.norm(normal)
    a = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(z, a)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    Rl = np.stack([x, y, z], axis=1)
    sphere_c = np.array([0.0, 0.0, height - Rs])
    verts, norms = [np.array([0.0, 0.0, height])], [np.array([0.0, 0.0, 1.0])]
    phi = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    for k in range(1, rings + 1):
        th = theta_max * k / rings
        ring = np.c_[Rs * np.sin(th) * np.cos(phi), Rs * np.sin(th) * np.sin(phi), np.full(segments, Rs * np.cos(th))]
        verts.extend(ring + sphere_c)
        norms.extend(ring / Rs)
    rim = np.asarray(verts[-segments:])
    skirt = rim.copy()
    skirt[:, 2] = -3.0  # sink below the scalp so no gap shows at grazing angles
    verts.extend(skirt)
    norms.extend(np.c_[np.cos(phi), np.sin(phi), np.zeros(segments)])
    tris = []
    for s in range(segments):
        tris.append([0, 1 + s, 1 + (s + 1) % segments])
    for k in range(rings):  # ring k..k+1, then rim..skirt
        r0, r1 = 1 + k * segments, 1 + (k + 1) * segments
        for s in range(segments):
            s1 = (s + 1) % segments
            tris.append([r0 + s, r1 + s, r1 + s1])
            tris.append([r0 + s, r1 + s1, r0 + s1])
    verts = np.asarray(verts) @ Rl.T + base
    norms = np.asarray(norms) @ Rl.T
    apex = base + z * height
    return verts, np.asarray(tris, dtype=np.int32), norms, apex


def head_phantom(cap_cfg, scene_cfg) -> SceneMesh:
    """The head phantom: its scalp (:func:`shaped_scalp`), a cap over the upper head, and the cap's
    electrodes.

    ``meta`` holds ``electrode_names`` and ``electrodes_H`` (N, 3), the apex of each dome (mm, frame H),
    ``electrode_normals_H``, the fiducials, and the head's ``scale`` and ``extents_mm``.
    """
    names = list(cap_cfg.electrodes)
    if len(set(names)) != len(names):
        raise ConfigError(f"eeg_cap.electrodes: duplicate names in {names}")
    head_cfg = scene_cfg.get("head")
    v, t, n, center, scale = shaped_scalp(head_cfg, int(scene_cfg.head_subdivisions))

    def placed(positions):  # montage positions, scaled with the head about its centre
        return positions if scale is None else center + (positions - center) * scale

    ref = placed(montage_positions(cap_cfg.montage, ["Fpz", "T7", "T8", "Oz", "Cz"]))
    ref_s, _ = _project_onto_surface(v, t, n, center, ref)
    # cap: everything above the plane through Fpz, T7, T8, Oz, lowered by a margin
    c0, up = _cap_plane(ref_s)
    centroids = v[t].mean(axis=1)
    on_cap = (centroids - c0) @ up > -float(cap_cfg.cap_margin_mm)
    part = np.where(on_cap, PART_CAP, PART_SCALP).astype(np.int32)
    albedo = np.where(on_cap[:, None], _albedo(scene_cfg.cap_color, 1), _albedo(scene_cfg.skin_color, 1))
    meshes = [SceneMesh(v, t, n, albedo.astype(np.float32), part)]

    base, normals = _project_onto_surface(v, t, n, center, placed(montage_positions(cap_cfg.montage, names)))
    apexes = []
    for i, (b, nr) in enumerate(zip(base, normals)):
        dv, dt, dn, apex = _dome(b, nr, float(cap_cfg.electrode_radius_mm), float(cap_cfg.electrode_height_mm))
        meshes.append(SceneMesh(dv, dt, dn, _albedo(scene_cfg.electrode_color, len(dt)), np.full(len(dt), PART_ELECTRODE0 + i)))
        apexes.append(apex)
    mesh = SceneMesh.concat(meshes)
    h = (v - c0) @ up
    mesh.meta = {
        "electrode_names": names,
        "electrodes_H": np.asarray(apexes),
        "electrode_normals_H": normals,
        "fiducial_names": list(FIDUCIALS),  # the names the export's head frame is built from
        "fiducials_H": _project_onto_surface(v, t, n, center, placed(montage_fiducials(cap_cfg.montage)))[0],
        "head_scale": [1.0, 1.0, 1.0] if scale is None else [float(x) for x in scale],
        "head_extents_mm": [*map(float, (v[h > 0].max(0) - v[h > 0].min(0))[:2]), float(h.max())],
    }
    return mesh


def montage_fiducials(montage: str) -> np.ndarray:
    """The montage's nasion, left and right preauricular points (mm, frame H of fsaverage)."""
    pos = mne.channels.make_standard_montage(montage).get_positions()
    return np.array([pos["nasion"], pos["lpa"], pos["rpa"]], dtype=float) * 1000.0


def checkerboard(inner_corners: tuple[int, int], square_mm: float, margin_squares: float = 1.0) -> SceneMesh:
    """A printed checkerboard with ``inner_corners = (cols, rows)`` on a white backing board.

    ``meta["corners_CB"]`` is (cols*rows, 3): inner corners in OpenCV's order (row by row).
    """
    cols, rows = int(inner_corners[0]), int(inner_corners[1])
    s = float(square_mm)
    verts, tris, part = [], [], []
    for j in range(rows + 1):
        for i in range(cols + 1):
            x0, x1, y0, y1 = (i - 1) * s, i * s, (j - 1) * s, j * s
            k = len(verts)
            verts += [[x0, y0, 0.0], [x1, y0, 0.0], [x1, y1, 0.0], [x0, y1, 0.0]]
            tris += [[k, k + 1, k + 2], [k, k + 2, k + 3]]
            p = PART_BOARD_BLACK if (i + j) % 2 == 0 else PART_BOARD_WHITE
            part += [p, p]
    m = margin_squares * s
    x0, x1, y0, y1 = -s - m, cols * s + m, -s - m, rows * s + m
    k = len(verts)
    # backing board a hair behind the squares (+z is away from the printed side)
    verts += [[x0, y0, 0.5], [x1, y0, 0.5], [x1, y1, 0.5], [x0, y1, 0.5]]
    tris += [[k, k + 1, k + 2], [k, k + 2, k + 3]]
    part += [PART_BOARD_WHITE, PART_BOARD_WHITE]
    verts = np.asarray(verts, dtype=float)
    part = np.asarray(part, dtype=np.int32)
    albedo = np.where((part == PART_BOARD_BLACK)[:, None], 0.06, 0.92).astype(np.float32) * np.ones((1, 3), np.float32)
    normals = np.tile([0.0, 0.0, -1.0], (len(verts), 1))
    jj, ii = np.mgrid[0:rows, 0:cols]
    corners = np.c_[ii.ravel() * s, jj.ravel() * s, np.zeros(rows * cols)]
    mesh = SceneMesh(verts, np.asarray(tris, dtype=np.int32), normals, albedo, part)
    mesh.meta = {"corners_CB": corners, "inner_corners": (cols, rows), "square_mm": s}
    return mesh
