"""The label transfer (eegexp/labels/transfer.py): eq. (1)-(2), the nearest-point search, depth at a click."""


import numpy as np
import pytest
from scipy.spatial import cKDTree

from eegexp.core import geometry as geo
from eegexp.core.camera import KINECT_V2_DEPTH
from eegexp.labels.transfer import depth_at_click, nearest_points, surface_normal, transfer_labels


def test_transfer_labels_against_eq_1_and_2_written_out(rng):
    from scipy.spatial.transform import Rotation

    T_R_K = geo.make_T(Rotation.random(random_state=3).as_matrix(), [-600, 20, 900])
    T_R_EF = geo.sample_poses(rng, 12, [250, 0, 150], [500, 500, 300], np.eye(3), [20, 20, 30])
    ref = 5
    electrodes_K_ref = rng.uniform(-100, 100, (8, 3)) + [0, 0, 950]
    out = transfer_labels(T_R_EF[ref], T_R_K, electrodes_K_ref, T_R_EF)
    assert out.shape == (12, 8, 3)
    for j in range(12):
        for i, p in enumerate(electrodes_K_ref):
            T_K_EL = np.eye(4)
            T_K_EL[:3, 3] = p  # identity orientation, as in the paper
            T_EF_EL = np.linalg.inv(T_R_EF[ref]) @ T_R_K @ T_K_EL  # eq. (1)
            T_K_EL_j = np.linalg.inv(T_R_K) @ T_R_EF[j] @ T_EF_EL  # eq. (2)
            np.testing.assert_allclose(out[j, i], T_K_EL_j[:3, 3], atol=1e-9)
    np.testing.assert_allclose(out[ref], electrodes_K_ref, atol=1e-9)


def _kdtree_nearest(depth, cam, pts):
    cloud = cam.backproject(depth)
    valid = depth > 0
    tree = cKDTree(cloud[valid])
    d, idx = tree.query(pts)
    return d, cloud[valid][idx]


@pytest.mark.parametrize("case", ["sim", "random_holes", "sparse"])
def test_window_search_equals_kdtree(case, rng):
    cam = KINECT_V2_DEPTH
    if case == "sim":
        from eegexp.capture.sim.rig import make_sim_rig
        from eegexp.config.composition import compose
        from eegexp.stages.capture import planned_poses

        cfg = compose([])
        rig = make_sim_rig(cfg, "test")
        plan = planned_poses(cfg, "test")
        frames = []
        for i in range(3):
            rig.prepare(i)
            rig.robot.move_to(plan[i])
            frames.append((rig.camera.grab().depth, rig.truth()["points_K"]))
    else:
        frames = []
        for _ in range(3):
            # a smooth bumpy surface with holes (and, for "sparse", mostly holes)
            v, u = np.mgrid[0:cam.height, 0:cam.width]
            z = 900 + 80 * np.sin(u / 37.0) * np.cos(v / 29.0) + rng.normal(0, 2, u.shape)
            keep = rng.random(u.shape) > (0.97 if case == "sparse" else 0.2)
            depth = np.where(keep, np.rint(z), 0).astype(np.uint16)
            frames.append((depth, None))
    for depth, truth_pts in frames:
        # points on, above, below and far off the surface, and behind occluders
        uv = rng.uniform([20, 20], [cam.width - 20, cam.height - 20], (40, 2))
        z = rng.uniform(600, 1400, 40)
        pts = cam.backproject_pixels(uv, z) + rng.normal(0, 30, (40, 3))
        if truth_pts is not None:
            pts = np.r_[pts, truth_pts, truth_pts + [0, 0, 60]]
        near, pix = nearest_points(depth, cam, pts, radius=4)
        d_tree, p_tree = _kdtree_nearest(depth, cam, pts)
        d_win = np.linalg.norm(near - pts, axis=1)
        np.testing.assert_allclose(d_win, d_tree, rtol=1e-9, atol=1e-9)
        # the pixel is the nearest point's own pixel
        np.testing.assert_allclose(cam.project(near), pix, atol=1e-6)


def test_nearest_points_of_an_empty_frame_is_nan():
    near, pix = nearest_points(np.zeros(KINECT_V2_DEPTH.shape, np.uint16), KINECT_V2_DEPTH, np.array([[0, 0, 1000.0]]))
    assert np.all(np.isnan(near)) and np.all(np.isnan(pix))


def test_depth_lookup_at_holes():
    cam = KINECT_V2_DEPTH
    depth = np.full(cam.shape, 1000, np.uint16)
    depth[100:105, 200:205] = 0  # a 5x5 hole
    depth[101, 201] = 0
    p, searched = depth_at_click(depth, cam, np.array([202.0, 102.0]), search_px=3)
    assert searched == 3.0 and p[2] == 1000.0
    np.testing.assert_allclose(cam.project(p), [202.0, 102.0], atol=1e-6)
    p, searched = depth_at_click(depth, cam, np.array([300.3, 50.2]), search_px=3)
    assert searched == 0.0 and np.isclose(p[2], 1000.0)
    with pytest.raises(ValueError, match="no depth within 1 px"):
        depth_at_click(depth, cam, np.array([202.0, 102.0]), search_px=1)
    with pytest.raises(ValueError, match="outside"):
        depth_at_click(depth, cam, np.array([600.0, 10.0]), search_px=3)
    # the normal of a fronto-parallel plane faces the camera
    n = surface_normal(depth, cam, np.array([300, 50]))
    assert n[2] < -0.99


def test_fiducials_marked_in_many_frames_are_carried_by_their_poses_and_one_slipped_click_does_not_move_them(rng):
    """Each mark into M by its frame's pose, then the per-axis median: marks of known points from known
    poses with 0.3 mm of noise give the points back within the noise; a click 25 mm off among five
    does not move them; a mark in a frame without a pose is left out and not counted."""
    from scipy.spatial.transform import Rotation

    from eegexp.labels.phantom import fuse_fiducial_marks

    truth = {"NAS": np.array([0.0, 95.0, -20.0]), "LPA": np.array([-75.0, 0.0, -40.0]), "RPA": np.array([75.0, 0.0, -40.0])}
    poses = {fr: geo.make_T(Rotation.random(random_state=fr).as_matrix(), rng.uniform(-300, 300, 3) + [0, 0, 800])
             for fr in range(5)}
    marks = [(n, fr, geo.transform_points(geo.inv(T), p) + 0.3 * rng.standard_normal(3))
             for fr, T in poses.items() for n, p in truth.items()]
    marks[4] = (marks[4][0], marks[4][1], marks[4][2] + [25.0, 0.0, 0.0])  # LPA of frame 1 slipped
    marks.append(("RPA", 99, np.array([1e3, 1e3, 1e3])))  # frame 99 was not registered
    fused = fuse_fiducial_marks(marks, poses)
    assert list(fused) == ["NAS", "LPA", "RPA"]
    for n, p in truth.items():
        assert fused[n]["n_views"] == 5 and fused[n]["frames"] == [0, 1, 2, 3, 4]
        assert np.linalg.norm(fused[n]["point"] - p) < 1.0, (n, fused[n]["point"], p)
    assert fused["LPA"]["spread_mm"] < 1.5  # the median distance: the slipped click is one of five
    assert fuse_fiducial_marks([("NAS", 99, np.zeros(3))], poses) == {}
