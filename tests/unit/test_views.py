"""Each electrode from many views (eegexp.labels.views): the frames it is looked for in (the most face-on ones,
and for an electrode that no frame faces squarely its least grazing ones where ``labels.views.fallback_min_cos``
is set), its blob in each, and its dome's apex on the fused scalp."""

import numpy as np

from eegexp.core import geometry as geo
from eegexp.labels.settings import ViewSettings
from eegexp.labels.views import facing_cos, select_views, view_min_cos


def _scene():
    """A head-sized sphere seen from above in an arc: electrode 0 on the crown, which every camera faces
    (cos 0.75-0.86, the middle of the arc best); electrode 1 on the side, which the arc's one end sees at
    61 degrees (cos 0.48) and the other not at all."""
    normals = np.array([[0.0, 0.0, 1.0], [0.6, 0.8, 0.0]])
    electrodes = 90.0 * normals
    eyes = [600 * np.array([np.sin(a), 0.5 * np.cos(a), np.cos(a)]) for a in np.linspace(-0.5, 0.5, 9)]
    poses = np.array([geo.look_at(e, np.zeros(3), np.array([1.0, 0.0, 0.0])) for e in eyes])  # T_EF_K
    return poses, electrodes, normals


def test_facing_cos_is_the_angle_between_the_normal_and_the_line_of_sight():
    poses, electrodes, normals = _scene()
    cos = facing_cos(poses, electrodes, normals)
    eye = poses[:, :3, 3]
    for i in range(2):
        sight = eye - electrodes[i]
        np.testing.assert_allclose(cos[:, i], sight @ normals[i] / np.linalg.norm(sight, axis=1), atol=1e-12)


def test_an_electrode_no_frame_faces_squarely_is_looked_for_in_its_least_grazing_frames():
    poses, electrodes, normals = _scene()
    cos = facing_cos(poses, electrodes, normals)
    assert (cos[:, 0] >= 0.7).all() and cos[:, 1].max() < 0.7 and (cos[:, 1] >= 0.3).sum() == 4
    strict = ViewSettings(min_cos=0.7, min_views=3, per_electrode=4)
    np.testing.assert_array_equal(view_min_cos(cos, strict), [0.7, 0.7])  # null: every electrode alike
    crown = set(np.argsort(-cos[:, 0], kind="stable")[:4])
    assert set(select_views(poses, electrodes, normals, strict)[0]) == crown  # electrode 1 gets no frame

    relaxed = ViewSettings(min_cos=0.7, min_views=3, per_electrode=5, fallback_min_cos=0.3)
    np.testing.assert_array_equal(view_min_cos(cos, relaxed), [0.7, 0.3])  # the crown keeps min_cos
    crown = set(np.argsort(-cos[:, 0], kind="stable")[:5])
    side = {int(j) for j in np.argsort(-cos[:, 1], kind="stable")[:5] if cos[j, 1] >= 0.3}
    assert side == {5, 6, 7, 8} and crown == {2, 3, 4, 5, 6}  # its four frames at cos >= 0.3, of its five best
    assert set(select_views(poses, electrodes, normals, relaxed)[0]) == crown | side
    # a fallback above min_cos never makes an electrode stricter than min_cos
    np.testing.assert_array_equal(view_min_cos(cos, ViewSettings(min_cos=0.7, fallback_min_cos=0.9)), [0.7, 0.7])


def test_the_scalp_normal_under_a_click_comes_from_the_fused_surface_not_from_the_click(rng):
    """A head of radius 80 mm sampled as a fused surface, a 3 mm dome of radius 5 mm on it at a lateral
    electrode: the normal a click askew gave (30 degrees off) becomes the scalp's under the dome, within
    a degree; where the surface has no ring around the click (off the model) the click's stays."""
    from eegexp.labels.views import scalp_normals

    d = rng.normal(size=(60000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    surface = 80.0 * d
    axis = np.array([0.0, 0.8, 0.6])
    near = np.linalg.norm(surface - 80.0 * axis, axis=1) < 5.0
    surface[near] += 3.0 * axis  # the electrode's dome
    tilt = geo.rotvec_to_matrix(np.radians(30.0) * np.array([1.0, 0.0, 0.0]))
    click, click_normal = 80.0 * axis + 2.0 * np.array([1.0, 0.0, 0.0]), tilt @ axis
    out = scalp_normals(surface, np.array([click, [0.0, 0.0, 300.0]]), np.array([click_normal, [0.0, 0.0, 1.0]]), 5.0)
    expect = click / np.linalg.norm(click)  # the sphere's normal under the click

    def angle(a, b):
        return np.degrees(np.arccos(np.clip(a @ b, -1, 1)))

    assert angle(click_normal, expect) > 25
    assert angle(out[0], expect) < 1.0
    np.testing.assert_array_equal(out[1], [0.0, 0.0, 1.0])


def test_a_dome_snapped_on_a_fused_scalp_stands_its_height_above_the_scalp_not_above_a_fitted_sphere(rng):
    """A head of radius 80 mm sampled as a fused surface (0.4 mm of noise along the normal) with a 3 mm dome of
    radius 6 mm on it: the snap from an estimate 2.5 mm to the side puts the apex on the dome's axis and its
    height above the scalp within 0.3 mm. (A sphere fitted algebraically to the ring around the dome comes out
    small and stands a millimetre above the scalp under it: the apex set on it was 1.0 mm out.)"""
    from eegexp.labels.views import snap_to_domes

    d = rng.normal(size=(60000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    surface = 80.0 * d
    axis = np.array([0.0, 0.6, 0.8])
    lateral = 80.0 * np.linalg.norm(np.cross(d, axis), axis=1)
    on = (d @ axis > 0) & (lateral < 6.0)
    cap_radius = (6.0**2 + 3.0**2) / (2 * 3.0)  # the spherical cap of base radius 6 and height 3
    surface[on] += (np.sqrt(cap_radius**2 - lateral[on] ** 2) - (cap_radius - 3.0))[:, None] * d[on]
    surface += 0.4 * rng.standard_normal(len(d))[:, None] * d
    apex = 83.0 * axis
    out, heights = snap_to_domes(surface, (apex + [2.5, 0.0, 0.0])[None], axis[None], 6.0, 3.0)
    err = out[0] - apex
    assert abs(err @ axis) < 0.3
    assert np.linalg.norm(err - (err @ axis) * axis) < 1.0
    assert 2.5 < heights[0] < 3.6  # measured above the scalp: the dome's height, less what noise rounds off


def test_a_dome_is_found_on_a_rough_fused_scalp_with_a_pit_in_the_ring_around_it():
    """A patch of the same head (0.4 mm of noise) with a pit 2.5 mm deep 11 mm from the dome, in the ring the
    base surface is fitted to, as a lateral electrode's scalp fused from grazing views has: the dome is found
    and its apex put within 1 mm of the truth on each of ten draws. (The sphere the snap fitted to the ring
    found no dome on three of them and was 1.4-1.7 mm out on three more.)"""
    from eegexp.labels.views import snap_to_domes

    axis = np.array([0.0, 0.6, 0.8])
    side = np.cross(axis, [1.0, 0.0, 0.0])
    side /= np.linalg.norm(side)
    pit_centre = 80.0 * (np.cos(0.14) * axis + np.sin(0.14) * side)
    cap_radius = (6.0**2 + 3.0**2) / (2 * 3.0)
    apex = 83.0 * axis
    for seed in range(10):
        rng = np.random.default_rng(seed)
        d = rng.normal(size=(30000, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        d = d[d @ axis > 0.85]
        surface = 80.0 * d
        lateral = 80.0 * np.linalg.norm(np.cross(d, axis), axis=1)
        on = lateral < 6.0
        surface[on] += (np.sqrt(cap_radius**2 - lateral[on] ** 2) - (cap_radius - 3.0))[:, None] * d[on]
        surface += 0.4 * rng.standard_normal(len(d))[:, None] * d
        pit = np.linalg.norm(surface - pit_centre, axis=1) < 3.0
        surface[pit] -= 2.5 * d[pit]
        out, heights = snap_to_domes(surface, (apex + [2.5, 0.0, 0.0])[None], axis[None], 6.0, 3.0)
        assert np.isfinite(heights[0]) and np.linalg.norm(out[0] - apex) < 1.0, (seed, out[0] - apex)


def _plane_window(blobs_mm: list[tuple[np.ndarray, float]]):
    """A Kinect-like depth camera looking at a blue plane 1 m away with light grey discs (centre in K, radius,
    mm) on it: the whole image as the window, its cloud, its colour."""
    from eegexp.core.camera import PinholeCamera, RGBDCamera

    cam = PinholeCamera(512, 424, 365.5, 365.5, 254.9, 205.4)
    camera = RGBDCamera(cam, cam, np.eye(4), name="plane")
    pts = cam.pixel_rays * 1000.0
    rgb = np.zeros(pts.shape, dtype=np.uint8)
    rgb[...] = (40, 60, 160)  # the cap
    for centre, r in blobs_mm:
        rgb[np.linalg.norm(pts - centre, axis=-1) < r] = (190, 190, 185)
    return camera, pts, rgb


def test_an_electrode_estimated_farther_off_than_the_search_is_found_whole_not_cut_at_the_search():
    from eegexp.labels.views import blob_point, detect

    true = np.array([0.0, 0.0, 1000.0])
    neighbour = np.array([35.0, 0.0, 1000.0])  # the next electrode: a 10-20 cap's spacing on a small head
    camera, pts, rgb = _plane_window([(true, 5.0), (neighbour, 5.0)])
    disc = blob_point(pts, *np.nonzero(np.linalg.norm(pts - true, axis=-1) < 5.0), camera, (0, 0))
    assert np.linalg.norm(disc - true) < 1.0  # ten pixels of 2.7 mm
    s = ViewSettings(search_mm=9.0, min_pixels=4)
    # the estimate 7 mm off, toward the neighbour: the blob is found, and its centroid is the whole disc's,
    # not that of the part of it within 9 mm of the estimate
    p = detect(rgb, pts, true + [7.0, 0.0, 0.0], s, camera, (0, 0))
    assert p is not None and np.linalg.norm(p - disc) < 1e-9
    # 11 mm off, away from the neighbour (as far as a lateral electrode's click): only the disc's rim lies
    # within the search, and the disc is found whole
    p = detect(rgb, pts, true - [11.0, 0.0, 0.0], s, camera, (0, 0))
    assert p is not None and np.linalg.norm(p - disc) < 1e-9
    # nothing within the search: none, though the neighbour lies within twice it
    assert detect(rgb, pts, true - [16.0, 0.0, 0.0], s, camera, (0, 0)) is None
    assert detect(rgb, pts, neighbour - [18.0, 0.0, 0.0], s, camera, (0, 0)) is None
