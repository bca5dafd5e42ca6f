"""Camera models and color-to-depth registration (eegexp/core/camera.py) against an analytic scene."""

import json

import cv2
import numpy as np
import pytest

from eegexp.artifacts.capture import read_camera
from eegexp.core import geometry as geo
from eegexp.core.camera import KINECT_V2_COLOR, KINECT_V2_DEPTH, PinholeCamera, RGBDCamera, kinect_v2, register_color_to_depth
from eegexp.core.errors import ArtifactError


def test_project_matches_opencv(rng):
    cam = KINECT_V2_DEPTH
    p = np.c_[rng.uniform(-400, 400, (200, 2)), rng.uniform(600, 2000, 200)]
    uv_cv, _ = cv2.projectPoints(p, np.zeros(3), np.zeros(3), cam.K, cam.dist_coeffs)
    np.testing.assert_allclose(cam.project(p), uv_cv.reshape(-1, 2), atol=1e-9)
    assert np.all(np.isnan(cam.project(np.array([[0.0, 0.0, -5.0]]))))


def test_backproject_then_project_is_identity(rng):
    cam = KINECT_V2_DEPTH
    # every pixel of the image, corners included, where Kinect's distortion is strongest
    uv = np.stack(np.meshgrid(np.arange(cam.width), np.arange(cam.height)), -1).reshape(-1, 2).astype(float)
    z = rng.uniform(500, 4500, len(uv))
    p = cam.backproject_pixels(uv, z)
    np.testing.assert_allclose(p[:, 2], z)
    np.testing.assert_allclose(cam.project(p), uv, atol=1e-6)


def test_organized_point_cloud(rng):
    cam = KINECT_V2_DEPTH
    depth = rng.integers(500, 4000, cam.shape).astype(np.uint16)
    depth[10:20, 30:40] = 0
    cloud = cam.backproject(depth)
    assert cloud.shape == (cam.height, cam.width, 3)
    assert np.all(np.isnan(cloud[10:20, 30:40]))
    valid = depth > 0
    np.testing.assert_allclose(cloud[valid][:, 2], depth[valid])
    v, u = np.nonzero(valid)
    np.testing.assert_allclose(cam.project(cloud[valid]), np.c_[u, v], atol=1e-6)
    with pytest.raises(ArtifactError, match="shape"):
        cam.backproject(np.zeros((10, 10)))


def test_kinect_preset_and_json_round_trip(tmp_path):
    cam = kinect_v2()
    assert cam.depth.shape == (424, 512) and cam.color.shape == (1080, 1920)
    np.testing.assert_allclose(cam.T_K_C[:3, 3], [52.0, 0, 0])
    np.testing.assert_allclose(cam.T_C_K @ cam.T_K_C, np.eye(4), atol=1e-12)
    path = tmp_path / "camera.json"
    path.write_text(json.dumps(cam.to_dict()))
    back = read_camera(path)
    assert back.depth.to_dict() == cam.depth.to_dict() and back.color.to_dict() == cam.color.to_dict()
    np.testing.assert_array_equal(back.T_K_C, cam.T_K_C)
    path.write_text("{not json")
    with pytest.raises(ArtifactError, match="camera.json"):
        read_camera(path)
    path.write_text(json.dumps({"depth": cam.depth.to_dict()}))
    with pytest.raises(ArtifactError, match="camera.json: key color is missing"):
        read_camera(path)


def _plane_scene(cam: RGBDCamera, T_K_C: np.ndarray):
    """A tilted textured plane seen by both cameras, rendered analytically.

    The plane's color at a 3D point is a smooth function of its K coordinates, so the color
    image is exact; the registered color at any depth pixel must be that function's value
    at the pixel's back-projected point (up to the nearest-pixel sampling).
    """
    n = np.array([0.1, -0.2, 1.0])
    n /= np.linalg.norm(n)
    d = 1200.0  # plane n . p_K = d

    def texture(p_K):
        r = 127 + 100 * np.sin(p_K[..., 0] / 40.0)
        g = 127 + 100 * np.cos(p_K[..., 1] / 55.0)
        b = np.clip((p_K[..., 2] - 1000.0) / 2.0, 0, 255)
        return np.stack([r, g, b], -1)

    # depth image: z of the ray-plane hit per depth pixel
    rays_K = cam.depth.pixel_rays
    depth = d / (rays_K @ n)
    # color image: each color pixel's ray, intersected with the plane in K
    rays_C = cam.color.pixel_rays
    R, t = T_K_C[:3, :3], T_K_C[:3, 3]
    dir_K = rays_C @ R.T
    s = (d - t @ n) / (dir_K @ n)
    p_K = t + s[..., None] * dir_K
    color = np.clip(np.rint(texture(p_K)), 0, 255).astype(np.uint8)
    return np.rint(depth).astype(np.uint16), color, texture


def test_registration_of_a_synthetic_plane():
    T_K_C = geo.make_T(geo.rotvec_to_matrix([0.01, -0.02, 0.005]), [52.0, 3.0, -2.0])
    cam = RGBDCamera(KINECT_V2_DEPTH, KINECT_V2_COLOR, T_K_C)
    depth, color, texture = _plane_scene(cam, T_K_C)
    reg = register_color_to_depth(color, depth, cam)
    assert reg.shape == (424, 512, 3) and reg.dtype == np.uint8
    # independent path: OpenCV's projection of the back-projected points into the color camera
    p_K = cam.depth.backproject(depth)
    rvec, _ = cv2.Rodrigues(cam.T_C_K[:3, :3])
    uv, _ = cv2.projectPoints(p_K.reshape(-1, 3), rvec, cam.T_C_K[:3, 3], cam.color.K, cam.color.dist_coeffs)
    uv = np.rint(uv.reshape(-1, 2)).astype(int)
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < 1920) & (uv[:, 1] >= 0) & (uv[:, 1] < 1080)
    expected = np.zeros((424 * 512, 3), np.uint8)
    expected[inside] = color[uv[inside, 1], uv[inside, 0]]
    expected = expected.reshape(424, 512, 3)
    assert np.mean(np.all(reg == expected, axis=-1)) > 0.999
    # and the registered color is the plane's texture at the pixel's own 3D point
    tex = texture(p_K)
    valid = inside.reshape(424, 512)
    err = np.abs(reg[valid].astype(float) - tex[valid])
    assert np.median(err) < 3.0
    # outside the color camera's field of view (Kinect's depth FOV is taller): black
    assert (~valid).sum() > 1000
    assert np.all(reg[~valid] == 0)


def test_registration_black_where_no_depth_and_behind_occluders():
    cam = kinect_v2()
    depth = np.full(cam.depth.shape, 1500, np.uint16)
    depth[100:120, 100:140] = 0
    # a near box in front of the wall: the color camera, 52 mm to the side, sees past its
    # edge onto wall points the depth camera sees, and cannot see wall points it hides
    depth[200:260, 200:260] = 700
    color = np.full(cam.color.shape + (3,), 200, np.uint8)
    reg = register_color_to_depth(color, depth, cam)
    assert np.all(reg[100:120, 100:140] == 0)
    assert np.all(reg[200:260, 200:260] == 200)
    hidden = np.all(reg[200:260, 180:200] == 0, axis=-1) | np.all(reg[200:260, 260:280] == 0, axis=-1)
    assert hidden.any()
    no_filter = register_color_to_depth(color, depth, cam, filter_occlusions=False)
    assert np.all(no_filter[200:260, 180:280] == 200)


def test_undistort_without_distortion_is_linear():
    cam = PinholeCamera(100, 80, 50.0, 60.0, 49.5, 39.5)
    xy = cam.undistort_pixels(np.array([[49.5, 39.5], [99.5, 39.5]]))
    np.testing.assert_allclose(xy, [[0, 0], [1.0, 0]])


def test_facing_keeps_the_pixels_that_see_their_surface_face_on():
    """The fusion's grazing-angle filter (eegexp.labels.registration.facing) on a plane tilted 60 deg: against the
    cosine of each pixel's line of sight with the plane's known normal, and holes make no normals."""
    from eegexp.labels.registration import facing

    cam = KINECT_V2_DEPTH
    th = np.radians(60.0)
    n = np.array([np.sin(th), 0.0, -np.cos(th)])  # towards the camera, tilted about y
    p0 = np.array([0.0, 0.0, 1000.0])
    rays = cam.pixel_rays
    cloud = rays * ((n @ p0) / (rays @ n))[..., None]
    cos_true = np.abs(cloud @ n) / np.linalg.norm(cloud, axis=-1)
    assert cos_true.min() < 0.45 and cos_true.max() > 0.55  # the threshold runs through the image
    cloud[100:110, 200:210] = np.nan
    got = facing(cloud, 0.5)
    inner = np.zeros(cam.shape, bool)
    inner[2:-2, 2:-2] = True
    near_hole = np.zeros(cam.shape, bool)
    near_hole[98:112, 198:212] = True
    clear = inner & ~near_hole & (np.abs(cos_true - 0.5) > 0.005)
    np.testing.assert_array_equal(got[clear], cos_true[clear] >= 0.5)
    assert not got[100:110, 200:210].any() and not got[:2].any() and not got[:, -2:].any()
