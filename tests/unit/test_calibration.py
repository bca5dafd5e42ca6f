"""Hand-eye calibration (eegexp/calibration/): QR24 against synthetic pairs and OpenCV, the board."""


import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from eegexp.calibration.board import board_corners, board_pose, detect_corners
from eegexp.calibration.methods import opencv_robot_world, refine_reprojection
from eegexp.calibration.qr24 import CalibrationError, qr24
from eegexp.core import geometry as geo
from eegexp.core.camera import KINECT_V2_DEPTH, PinholeCamera

T_R_K_TRUE = geo.make_T(Rotation.from_rotvec([-1.8, 1.8, -0.66]).as_matrix(), [-392.8, 0.0, 1086.0])
T_EF_CB_TRUE = geo.make_T(Rotation.from_rotvec([-1.8, 1.8, -0.66]).as_matrix(), [61.3, 140.0, 201.4])


PINHOLE = PinholeCamera(512, 424, 365.5, 365.5, 254.9, 205.4)  # no distortion: rays are linear in (u, v)


def synthetic_pairs(rng, n=40, robot_noise=(0.0, 0.0), camera_noise=(0.0, 0.0)):
    """Robot poses in the paper's workspace and the camera poses they imply, with optional
    Gaussian noise (mm, deg) on each, like OpenCV's own hand-eye test data."""
    T_R_EF = geo.sample_poses(rng, n, [250, 0, 150], [500, 500, 300], np.eye(3), [25, 25, 35])
    T_K_CB = geo.inv(T_R_K_TRUE)[None] @ T_R_EF @ T_EF_CB_TRUE[None]

    def noisy(T, sig_mm, sig_deg):
        if sig_mm == 0 and sig_deg == 0:
            return T
        dR = geo.rotvec_to_matrix(np.radians(sig_deg) * rng.standard_normal((len(T), 3)))
        out = T.copy()
        out[:, :3, :3] = dR @ T[:, :3, :3]
        out[:, :3, 3] += sig_mm * rng.standard_normal((len(T), 3))
        return out

    return noisy(T_R_EF, *robot_noise), noisy(T_K_CB, *camera_noise)


def err(T, T_true):
    dt, dr = geo.pose_distance(T, T_true)
    return float(dt), float(np.radians(dr))


def test_qr24_noise_free_recovers_to_1e_8(rng):
    T_R_EF, T_K_CB = synthetic_pairs(rng)
    T_R_K, T_EF_CB = qr24(list(T_R_EF), list(T_K_CB))
    for T, T_true in ((T_R_K, T_R_K_TRUE), (T_EF_CB, T_EF_CB_TRUE)):
        dt, dr = err(T, T_true)
        assert dt < 1e-8 and dr < 1e-8


def test_qr24_noisy_within_bounds(rng):
    # UR3-like robot noise (0.1 mm, 0.01 deg) and PnP-like camera noise (1 mm, 0.2 deg), 40 pairs,
    # the camera about 1 m away. Over 40 such trials QR24's T_R_K was off by 3.2 mm / 0.19 deg on
    # average and 9.1 mm / 0.51 deg at worst (the camera's rotation noise acts on a 1 m lever).
    # Bounds: mean over 8 trials below 6 mm / 0.4 deg, every trial below 12 mm / 0.7 deg.
    errors = []
    for _ in range(8):
        T_R_EF, T_K_CB = synthetic_pairs(rng, 40, (0.1, 0.01), (1.0, 0.2))
        T_R_K, _ = qr24(T_R_EF, T_K_CB)
        errors.append(geo.pose_distance(T_R_K, T_R_K_TRUE))
    errors = np.array(errors)
    assert errors[:, 0].mean() < 6.0 and errors[:, 1].mean() < 0.4
    assert np.all(errors[:, 0] < 12.0) and np.all(errors[:, 1] < 0.7)


@pytest.mark.parametrize("method", ["shah", "li"])
def test_agrees_with_opencv_robot_world_hand_eye(rng, method):
    T_R_EF, T_K_CB = synthetic_pairs(rng)
    T_R_K_cv, T_EF_CB_cv = opencv_robot_world(T_R_EF, T_K_CB, method)
    T_R_K, T_EF_CB = qr24(T_R_EF, T_K_CB)
    for a, b in ((T_R_K_cv, T_R_K), (T_EF_CB_cv, T_EF_CB)):
        dt, dr = err(a, b)
        assert dt < 1e-4 and dr < 1e-6
    # with noise they stay as close to each other as each is to the truth (worst of 40 trials:
    # 7.7 mm / 0.43 deg for Shah, 9.3 mm / 0.57 deg for Li)
    T_R_EF, T_K_CB = synthetic_pairs(rng, 40, (0.1, 0.01), (1.0, 0.2))
    dt, dr = geo.pose_distance(opencv_robot_world(T_R_EF, T_K_CB, method)[0], qr24(T_R_EF, T_K_CB)[0])
    assert dt < 12.0 and dr < 0.8


def test_degenerate_rotations_about_one_axis_are_refused(rng):
    n = 20
    T_R_EF = np.stack([geo.make_T(geo.rotvec_to_matrix([0, 0, a]), rng.uniform(-200, 200, 3))
                       for a in np.linspace(-0.6, 0.6, n)])
    T_K_CB = geo.inv(T_R_K_TRUE)[None] @ T_R_EF @ T_EF_CB_TRUE[None]
    with pytest.raises(CalibrationError, match="all about one axis"):
        qr24(T_R_EF, T_K_CB)


def test_input_checks(rng):
    T_R_EF, T_K_CB = synthetic_pairs(rng, 10)
    with pytest.raises(CalibrationError, match="mismatched counts: 10 robot poses but 9"):
        qr24(T_R_EF, T_K_CB[:9])
    with pytest.raises(CalibrationError, match="at least 3"):
        qr24(T_R_EF[:2], T_K_CB[:2])
    bad = T_K_CB.copy()
    bad[4, 0, 3] = np.inf
    with pytest.raises(CalibrationError, match="camera pose 4 has non-finite"):
        qr24(T_R_EF, bad)


def test_reprojection_refinement_recovers_truth_from_a_perturbed_start(rng):
    T_R_EF, T_K_CB = synthetic_pairs(rng, 15)
    corners_CB = board_corners((8, 5), 40.0)
    corners = [KINECT_V2_DEPTH.project(geo.transform_points(T, corners_CB)) for T in T_K_CB]
    start_K = T_R_K_TRUE @ geo.make_T(geo.rotvec_to_matrix([0.01, -0.01, 0.02]), [5, -4, 3])
    start_CB = T_EF_CB_TRUE @ geo.make_T(geo.rotvec_to_matrix([-0.01, 0.02, 0.0]), [-3, 2, 6])
    T_R_K, T_EF_CB = refine_reprojection(start_K, start_CB, T_R_EF, corners, corners_CB, KINECT_V2_DEPTH)
    assert geo.pose_distance(T_R_K, T_R_K_TRUE)[0] < 1e-4
    assert geo.pose_distance(T_EF_CB, T_EF_CB_TRUE)[1] < 1e-5


def _render_board(T_K_CB, cam=PINHOLE, cols=8, rows=5, s=40.0, ss=4):
    """An ideal board image, 4x4 supersampled: each sub-pixel ray meets the board plane and
    takes its square's color (black, white, or the grey background)."""
    off = (np.arange(ss) + 0.5) / ss - 0.5
    u = (np.arange(cam.width)[None, :, None, None] + off[None, None, None, :])
    v = (np.arange(cam.height)[:, None, None, None] + off[None, None, :, None])
    x = np.broadcast_to((u - cam.cx) / cam.fx, (cam.height, cam.width, ss, ss))
    y = np.broadcast_to((v - cam.cy) / cam.fy, (cam.height, cam.width, ss, ss))
    rays = np.stack([x, y, np.ones_like(x)], -1)
    T_CB_K = geo.inv(T_K_CB)
    d = rays @ T_CB_K[:3, :3].T
    o = T_CB_K[:3, 3]
    t = -o[2] / d[..., 2]
    p = o + t[..., None] * d
    i = np.floor(p[..., 0] / s).astype(int) + 1
    j = np.floor(p[..., 1] / s).astype(int) + 1
    on = (i >= -1) & (i <= cols + 1) & (j >= -1) & (j <= rows + 1)
    black = ((i + j) % 2 == 0) & (i >= 0) & (i <= cols) & (j >= 0) & (j <= rows)
    img = np.where(on, np.where(black, 20.0, 235.0), 120.0).mean(axis=(2, 3))
    return np.dstack([np.rint(img).astype(np.uint8)] * 3)


@pytest.mark.parametrize("roll_deg", [0.0, 180.0, 90.0])
def test_detected_corner_order_follows_the_board_not_the_image(roll_deg):
    # the same board rolled by half a turn must still give corner 0 at the same physical corner
    corners_CB = board_corners((8, 5), 40.0)
    T_K_CB = geo.make_T(geo.rotvec_to_matrix([0.15, -0.1, np.radians(roll_deg)]), [-80.0, -40.0, 900.0])
    img = _render_board(T_K_CB)
    found = detect_corners(img, (8, 5))
    assert found is not None
    expected = PINHOLE.project(geo.transform_points(T_K_CB, corners_CB))
    e = np.linalg.norm(found - expected, axis=1)
    assert e.mean() < 0.2 and e.max() < 0.4
    pose = board_pose(found, corners_CB, PINHOLE)
    dt, dr = geo.pose_distance(pose.T_K_CB, T_K_CB)
    assert dt < 3.0 and dr < 0.5 and pose.reprojection_px < 0.3


def _board_depth(T_K_CB, cam, offset_mm, noise_mm, rng, cols=8, rows=5, s=40.0):
    """A uint16 depth image of the board's plane (and one square beyond its inner corners) read
    ``offset_mm`` too far with Gaussian noise; nothing elsewhere."""
    T_CB_K = geo.inv(T_K_CB)
    d = cam.pixel_rays @ T_CB_K[:3, :3].T
    t = -T_CB_K[2, 3] / d[..., 2]  # the ray (x, y, 1) scaled to the plane: its z is t
    p = T_CB_K[:3, 3] + t[..., None] * d
    on = (p[..., 0] > -s) & (p[..., 0] < cols * s) & (p[..., 1] > -s) & (p[..., 1] < rows * s) & (t > 0)
    z = t + offset_mm + noise_mm * rng.standard_normal(t.shape)
    return np.where(on, np.rint(z), 0).astype(np.uint16)


def test_depth_offset_recovered_from_boards_and_a_frame_without_one_left_out(rng):
    from eegexp.calibration.depth import board_residuals, depth_offset

    poses = [geo.make_T(geo.rotvec_to_matrix(rng.normal(0, 0.25, 3)), [rng.uniform(-60, 60), rng.uniform(-40, 40),
                                                                      rng.uniform(800, 1100)]) for _ in range(5)]
    depths = [_board_depth(T, PINHOLE, 2.4, 1.5, rng) for T in poses]
    r, z = board_residuals(depths[0], poses[0], PINHOLE, (8, 5), 40.0)
    assert len(r) > 1000 and np.all((z > 700) & (z < 1300))
    assert abs(np.median(r) - 2.4) < 0.15  # thousands of pixels: the median within a tenth of the noise
    away = geo.make_T(np.eye(3), [0.0, 0.0, -900.0])  # behind the camera: no pixel of it
    off = depth_offset([0, 1, 2, 3, 4, 5], depths + [depths[0]], poses + [away], PINHOLE, (8, 5), 40.0)
    assert off.frames.tolist() == [0, 1, 2, 3, 4]
    assert abs(off.offset_mm - 2.4) < 0.1 and off.stderr_mm < 0.1
    # the board's pose a millimetre closer than it is in every frame: read as a millimetre more offset
    closer = [geo.make_T(T[:3, :3], T[:3, 3] * (1 - 1.0 / T[2, 3])) for T in poses]
    assert abs(depth_offset(range(5), depths, closer, PINHOLE, (8, 5), 40.0).offset_mm - 3.4) < 0.15
    with pytest.raises(ValueError, match="no frame shows the board"):
        depth_offset([5], [depths[0]], [away], PINHOLE, (8, 5), 40.0)


def test_a_depth_offset_is_taken_out_of_a_sessions_depth_and_no_measurement_stays_none():
    import dataclasses
    import pickle

    from eegexp.calibration.depth import OffsetDepth, with_depth_offset
    from eegexp.core.data import SessionFrames

    raw = np.array([[0, 1000], [1001, 2]], dtype=np.uint16)
    frames = {3: raw}
    session = SessionFrames("s", np.array([3]), np.zeros((1, 6)), None, frames.get, frames.get, str)
    assert with_depth_offset(session, None) is session and with_depth_offset(session, 0.0) is session
    out = with_depth_offset(session, 2.4)
    assert isinstance(out.load_depth, OffsetDepth) and out.load_color is session.load_color
    d = out.load_depth(3)
    assert d.dtype == np.float32
    np.testing.assert_allclose(d, [[0.0, 997.6], [998.6, 0.0]], atol=1e-3)  # 0 stays 0; 2 - 2.4 is no depth
    again = pickle.loads(pickle.dumps(out.load_depth))  # worker processes load their own frames
    np.testing.assert_array_equal(again(3), d)
    assert dataclasses.replace(out, frames=np.array([3])).load_depth is out.load_depth
