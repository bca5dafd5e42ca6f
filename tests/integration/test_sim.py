"""The simulated rig against its own truth."""

import cv2
import numpy as np
import pytest

from eegexp.capture.sim.rig import make_sim_rig
from eegexp.core import geometry as geo
from eegexp.core.camera import register_color_to_depth
from eegexp.stages.capture import planned_poses

# the simulator hides a factory-calibration error on purpose; the geometry checks switch it off
EXACT_FACTORY_CALIBRATION = [
    "rig.sim.camera.extrinsic_error_mm=0", "rig.sim.camera.extrinsic_error_deg=0",
    "rig.sim.camera.focal_error=0", "rig.sim.camera.principal_point_error_px=0",
]


def grab(rig, plan, i):
    rig.prepare(i)
    rig.robot.move_to(plan[i])
    return rig.camera.grab(), rig.truth()


@pytest.fixture(scope="module")
def head_rig():
    from eegexp.config.composition import compose

    cfg = compose([])
    return cfg, make_sim_rig(cfg, "train"), planned_poses(cfg, "train")


def test_same_frame_is_byte_identical_across_rigs(head_rig):
    cfg, rig, plan = head_rig
    other = make_sim_rig(cfg, "train")
    a, ta = grab(rig, plan, 3)
    b, tb = grab(other, plan, 3)
    assert np.array_equal(a.color, b.color) and np.array_equal(a.depth, b.depth)
    assert a.t_color == b.t_color and np.array_equal(ta["T_R_EF"], tb["T_R_EF"])
    c, _ = grab(rig, plan, 4)
    assert not np.array_equal(a.depth, c.depth)


def test_frames_look_like_a_kinect(head_rig):
    cfg, rig, plan = head_rig
    f, truth = grab(rig, plan, 0)
    assert f.color.shape == (1080, 1920, 3) and f.color.dtype == np.uint8
    assert f.depth.shape == (424, 512) and f.depth.dtype == np.uint16
    valid = f.depth > 0
    assert 0.9 < valid.mean() < 1.0  # holes exist, but most pixels measure
    assert f.depth[valid].min() >= 500 and f.depth.max() <= 4500
    # the head is nearer than the wall
    assert np.percentile(f.depth[valid], 1) < 1300 < np.median(f.depth[valid])


def test_electrodes_appear_where_the_truth_says():
    from eegexp.config.composition import compose

    # without the hidden factory-calibration error, which shifts the registration on purpose
    cfg = compose(EXACT_FACTORY_CALIBRATION)
    rig = make_sim_rig(cfg, "train")
    plan = planned_poses(cfg, "train")
    cam = rig.camera.model
    offsets, depth_err = [], []
    for i in range(4):
        f, truth = grab(rig, plan, i)
        reg = register_color_to_depth(f.color, f.depth, cam).astype(float)
        T_K_H = truth["T_K_O"]
        normals_K = rig.world.mesh.meta["electrode_normals_H"] @ T_K_H[:3, :3].T
        for p, uv, vis, n in zip(truth["points_K"], truth["pixels"], truth["visible"], normals_K):
            if not vis or -n @ p / np.linalg.norm(p) < 0.5:
                continue  # hidden, or seen so obliquely that the sensor drops it
            u, v = np.rint(uv).astype(int)
            win = reg[v - 3 : v + 4, u - 3 : u + 4]
            # electrodes are light grey; the cap around them is dark blue
            bright = (win[..., 0] > 110) & (np.abs(win[..., 0] - win[..., 2]) < 40)
            assert bright.sum() >= 3, f"frame {i}: no electrode near its true pixel {uv}"
            vv, uu = np.nonzero(bright)
            offsets.append(np.hypot(uu.mean() - 3 - (uv[0] - u), vv.mean() - 3 - (uv[1] - v)))
            d = f.depth[v, u]
            if d:
                depth_err.append(float(d) - p[2] - cfg.rig.sim.camera.depth_bias_mm)
    assert len(offsets) >= 12
    # the visible blob's centre sits within about a pixel of the true apex (oblique views shift it)
    # (the blob of a 3 mm dome seen obliquely is centred between its apex and its base)
    assert np.median(offsets) < 1.2 and np.max(offsets) < 2.5
    assert np.median(np.abs(depth_err)) < 4.0
    # 2D truth is the projection of 3D truth through the camera as it really is
    np.testing.assert_allclose(rig.world.true_camera.depth.project(truth["points_K"]), truth["pixels"])


def test_checkerboard_corners_where_the_truth_says():
    from eegexp.config.composition import compose

    # without the hidden factory-calibration error, corners must land within a fraction of a pixel
    cfg = compose(EXACT_FACTORY_CALIBRATION)
    rig = make_sim_rig(cfg, "calib")
    plan = planned_poses(cfg, "calib")
    corners_CB = rig.world.mesh.meta["corners_CB"]
    errors = []
    for i in range(3):
        f, truth = grab(rig, plan, i)
        reg = register_color_to_depth(f.color, f.depth, rig.camera.model)
        ok, found = cv2.findChessboardCornersSB(cv2.cvtColor(reg, cv2.COLOR_RGB2GRAY), (8, 5))
        assert ok, f"board not found in frame {i}"
        expected = rig.camera.model.depth.project(geo.transform_points(truth["T_K_O"], corners_CB))
        found = found.reshape(-1, 2)
        if np.linalg.norm(found[0] - expected[0]) > np.linalg.norm(found[0] - expected[-1]):
            found = found[::-1]  # OpenCV may order the corners from the other end
        errors.append(np.linalg.norm(found - expected, axis=1))
    assert np.mean(errors) < 0.5


def test_depth_noise_grows_with_distance_as_configured():
    from eegexp.config.composition import compose

    cfg = compose(["rig.sim.camera.depth_bias_mm=0"])
    rig = make_sim_rig(cfg, "train")
    plan = planned_poses(cfg, "train")
    # the wall (z = 2200 mm) fills the image corners; its noise is base + k (z/1m)^2
    samples = []
    for i in range(3):
        f, _ = grab(rig, plan, i)
        block = f.depth[60:120, 40:140].astype(float)
        samples.append(block[block > 0] - 2200.0)
    s = np.concatenate(samples)
    c = cfg.rig.sim.camera
    expected = c.depth_noise_base_mm + c.depth_noise_mm_at_1m * 2.2**2
    assert abs(np.mean(s)) < 0.5
    assert 0.8 * expected < np.std(s) < 1.25 * expected


def test_robot_reports_plan_but_really_sits_elsewhere(head_rig):
    cfg, rig, plan = head_rig
    dts = []
    for i in range(5):
        _, truth = grab(rig, plan, i)
        reported, _ = rig.robot.get_pose()
        assert geo.pose_distance(reported, plan[i])[0] < 0.1
        dts.append(geo.pose_distance(reported, truth["T_R_EF"])[0])
    # unmodelled kinematics: millimetres off, not zero and not wild
    assert 0.1 < np.mean(dts) < 5.0
