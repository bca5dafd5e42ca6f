"""Geometry (eegexp/core/geometry.py) against scipy and OpenCV."""

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from eegexp.core import geometry as geo
from eegexp.core.errors import GeometryError


def random_T(rng, n=None):
    shape = () if n is None else (n,)
    R = Rotation.random(n, random_state=rng).as_matrix()
    t = rng.uniform(-500, 500, shape + (3,))
    return geo.make_T(R, t)


def test_rotvec_matches_opencv_rodrigues(rng):
    for rv in rng.normal(size=(50, 3)) * 1.5:
        R_cv, _ = cv2.Rodrigues(rv)
        np.testing.assert_allclose(geo.rotvec_to_matrix(rv), R_cv, atol=1e-12)
        back = geo.matrix_to_rotvec(R_cv)
        rv_cv, _ = cv2.Rodrigues(R_cv)
        np.testing.assert_allclose(back, rv_cv.ravel(), atol=1e-9)


def test_rotvec_against_rodrigues_formula(rng):
    # the closed form R = I + sin(a) K + (1 - cos(a)) K^2, written independently here
    for rv in rng.normal(size=(20, 3)):
        a = np.linalg.norm(rv)
        k = rv / a
        K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        R = np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * K @ K
        np.testing.assert_allclose(geo.rotvec_to_matrix(rv), R, atol=1e-12)


def test_rotvec_ur_convention_angle_in_0_pi(rng):
    R = Rotation.random(200, random_state=rng).as_matrix()
    rv = geo.matrix_to_rotvec(R)
    angles = np.linalg.norm(rv, axis=1)
    assert np.all(angles <= np.pi + 1e-12)
    np.testing.assert_allclose(geo.rotvec_to_matrix(rv), R, atol=1e-10)
    # the edge cases: identity and a half turn
    np.testing.assert_allclose(geo.matrix_to_rotvec(np.eye(3)), 0.0, atol=1e-15)
    half = geo.rotvec_to_matrix([0.0, np.pi, 0.0])
    rv_half = geo.matrix_to_rotvec(half)
    assert np.isclose(np.linalg.norm(rv_half), np.pi)
    np.testing.assert_allclose(geo.rotvec_to_matrix(rv_half), half, atol=1e-12)


def test_inverse_and_composition(rng):
    T_a_b, T_b_c = random_T(rng), random_T(rng)
    np.testing.assert_allclose(geo.inv(T_a_b) @ T_a_b, np.eye(4), atol=1e-12)
    np.testing.assert_allclose(geo.inv(T_a_b), np.linalg.inv(T_a_b), atol=1e-9)
    p_c = rng.normal(size=(10, 3)) * 100
    p_a = geo.transform_points(geo.compose(T_a_b, T_b_c), p_c)
    np.testing.assert_allclose(p_a, geo.transform_points(T_a_b, geo.transform_points(T_b_c, p_c)), atol=1e-9)
    homog = (T_a_b @ T_b_c @ np.c_[p_c, np.ones(10)].T).T[:, :3]
    np.testing.assert_allclose(p_a, homog, atol=1e-9)


def test_batched_transform_points(rng):
    T = random_T(rng, 4)
    p = rng.normal(size=(4, 6, 3))
    out = geo.transform_points(T, p)
    for i in range(4):
        np.testing.assert_allclose(out[i], geo.transform_points(T[i], p[i]), atol=1e-12)


def test_pose_round_trip(rng):
    T = random_T(rng, 30)
    pose = geo.T_to_pose(T)
    assert pose.shape == (30, 6)
    np.testing.assert_allclose(geo.pose_to_T(pose), T, atol=1e-10)
    with pytest.raises(GeometryError, match="6 values"):
        geo.pose_to_T([1, 2, 3])


def test_pose_distance_against_scipy(rng):
    T_a, T_b = random_T(rng, 20), random_T(rng, 20)
    dt, dr = geo.pose_distance(T_a, T_b)
    np.testing.assert_allclose(dt, np.linalg.norm(T_a[:, :3, 3] - T_b[:, :3, 3], axis=1))
    rel = Rotation.from_matrix(T_a[:, :3, :3]).inv() * Rotation.from_matrix(T_b[:, :3, :3])
    np.testing.assert_allclose(dr, np.degrees(rel.magnitude()), atol=1e-9)
    # tiny angles stay accurate (arccos alone would not)
    small = geo.make_T(geo.rotvec_to_matrix([1e-7, 0, 0]))
    assert np.isclose(geo.pose_distance(np.eye(4), small)[1], np.degrees(1e-7), rtol=1e-6)


def test_project_to_so3(rng):
    R = Rotation.random(random_state=rng).as_matrix()
    noisy = R + rng.normal(scale=1e-3, size=(3, 3))
    P = geo.project_to_so3(noisy)
    np.testing.assert_allclose(P.T @ P, np.eye(3), atol=1e-12)
    assert np.isclose(np.linalg.det(P), 1.0)
    assert np.linalg.norm(P - R) < np.linalg.norm(noisy - R) + 1e-3
    # a reflection is mapped to a proper rotation
    assert np.isclose(np.linalg.det(geo.project_to_so3(np.diag([1.0, 1.0, -1.0]))), 1.0)


def test_look_at_optical_frame():
    T = geo.look_at([0, 0, 1000], [0, 0, 0], [0, 1, 0])
    z = T[:3, 2]
    np.testing.assert_allclose(z, [0, 0, -1], atol=1e-12)
    # the target is on the optical axis, in front of the camera
    p = geo.transform_points(geo.inv(T), np.array([[0.0, 0.0, 0.0]]))
    np.testing.assert_allclose(p[0], [0, 0, 1000], atol=1e-9)
    # image "up" (-y) points along the world up vector's projection
    assert T[:3, 1] @ np.array([0, 1, 0]) < 0
    assert np.isclose(np.linalg.det(T[:3, :3]), 1.0)
    with pytest.raises(GeometryError):
        geo.look_at([0, 0, 1], [0, 0, 0], [0, 0, 1])


def test_sample_poses_within_box_and_limits(rng):
    center, size = np.array([250.0, 0, 150]), np.array([500.0, 500, 300])
    R_nom = geo.rotvec_to_matrix([0.1, -0.2, 0.3])
    limits = np.array([20.0, 10.0, 30.0])
    T = geo.sample_poses(rng, 500, center, size, R_nom, limits)
    assert T.shape == (500, 4, 4)
    assert np.all(np.abs(T[:, :3, 3] - center) <= size / 2)
    dev = geo.orientation_deviation_deg(R_nom, T[:, :3, :3])
    assert np.all(np.abs(dev) <= limits + 1e-9)
    # the box is actually covered, not a corner of it
    assert np.all(np.ptp(T[:, :3, 3], axis=0) > 0.9 * size)
    # the deviation angles invert the sampling rotation
    ang = np.array([[5.0, -7.0, 12.0]])
    R = R_nom @ geo.euler_xyz_to_matrix(ang)
    np.testing.assert_allclose(geo.orientation_deviation_deg(R_nom, R), ang, atol=1e-9)


def test_check_transform():
    geo.check_transform(np.eye(4), "T")
    bad = np.eye(4)
    bad[0, 0] = 2
    with pytest.raises(GeometryError, match="T_R_K"):
        geo.check_transform(bad, "T_R_K")
    with pytest.raises(GeometryError, match="non-finite"):
        geo.check_transform(np.full((4, 4), np.nan), "T")
