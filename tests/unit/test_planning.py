"""Pose planning and the plan checks (eegexp/capture/planning.py)."""


import numpy as np
import pandas as pd
import pytest

from eegexp.capture.planning import check_plan, check_start, move_samples
from eegexp.config.composition import compose
from eegexp.core import geometry as geo
from eegexp.core.errors import ArtifactError, ConfigError, PlanError
from eegexp.stages.capture import planned_poses
from tests.helpers import small_capture_overrides


def test_check_plan_orientation_and_step_limits():
    cfg = compose([])
    limits = cfg.rig.limits
    T = np.stack([geo.make_T(t=[250, 0, 150]), geo.make_T(geo.euler_xyz_to_matrix([0, 45, 0]), [250, 0, 150])])
    with pytest.raises(PlanError, match=r"pose 1 rotates 45.0 deg about the flange y axis"):
        check_plan(T, limits)
    far = np.stack([geo.make_T(t=[100, 0, 150]), geo.make_T(t=[400, 0, 150])])
    check_plan(far, limits)
    cfg2 = compose(["rig.limits.max_step_mm=100"])
    with pytest.raises(PlanError, match="step from pose 0 to pose 1 is 300.0 mm"):
        check_plan(far, cfg2.rig.limits)
    bad = far.copy()
    bad[1, 0, 3] = np.nan
    with pytest.raises(PlanError, match="pose 1 has non-finite"):
        check_plan(bad, limits)


def _T(euler_deg, t=(250.0, 0.0, 150.0)):
    return geo.make_T(geo.euler_xyz_to_matrix(euler_deg), t)


def test_moves_are_checked_along_the_way_not_only_at_their_ends():
    limits = compose(["rig=ur_kinect"]).rig.limits  # orientation limits 30, 30, 40 deg about the nominal
    a, b = _T([-28, 20, -40]), _T([-28, -28, 40])
    check_plan(a[None], limits)
    check_plan(b[None], limits)  # each end is inside ...
    with pytest.raises(PlanError, match=r"the move from pose 0 to pose 1, \d+% of the way, rotates -30\.\d deg about "
                                        r"the flange x axis, beyond rig.limits.orientation.limits_deg\[0\] = 30"):
        check_plan(np.stack([a, b]), limits)  # ... but the shortest rotation between them leaves the x limit
    check_plan(np.stack([a, _T([-28, 20, 40])]), limits)  # about one axis: stays inside
    # the samples are moveL's path: positions on the line, rotations by scipy's own slerp
    from scipy.spatial.transform import Rotation, Slerp

    c = _T([10, -5, 20], (300.0, 40.0, 100.0))
    T, seg, frac = move_samples(np.stack([a, b, c]), max_deg=2.0, max_mm=3.0)
    assert set(seg) == {0, 1} and (0 < frac).all() and (frac < 1).all()
    for k, (A, B) in enumerate(((a, b), (b, c))):
        f = frac[seg == k]
        ref = Slerp([0, 1], Rotation.from_matrix(np.stack([A[:3, :3], B[:3, :3]])))(f).as_matrix()
        np.testing.assert_allclose(T[seg == k, :3, :3], ref, atol=1e-9)
        np.testing.assert_allclose(T[seg == k, :3, 3], A[:3, 3] + f[:, None] * (B[:3, 3] - A[:3, 3]), atol=1e-9)
        angle = np.degrees(np.linalg.norm((Rotation.from_matrix(A[:3, :3]).inv() * Rotation.from_matrix(B[:3, :3])).as_rotvec()))
        dist = np.linalg.norm(B[:3, 3] - A[:3, 3])
        assert len(f) + 1 >= max(angle / 2.0, dist / 3.0)  # no two samples farther apart than asked


def test_the_first_move_is_checked_from_where_the_robot_stands():
    limits = compose(["rig=ur_kinect", "rig.limits.max_step_mm=100"]).rig.limits
    first = _T([0, 0, 0])
    check_start(_T([0, 0, 5], (300.0, 0.0, 150.0)), first, limits, first=0)  # 50 mm away, inside: fine
    with pytest.raises(PlanError, match=r"the robot's current pose \(\[250.0, 0.0, 400.0\] mm\) at \[250.0, 0.0, 400.0\] mm "
                                        r"leaves rig.limits.workspace along z .*move the robot into rig.limits by hand"):
        check_start(_T([0, 0, 0], (250.0, 0.0, 400.0)), first, limits, first=0)
    with pytest.raises(PlanError, match=r"the robot's current pose .* rotates 35.0 deg about the flange y axis"):
        check_start(_T([0, 35, 0]), first, limits, first=0)
    with pytest.raises(PlanError, match=r"step from the robot's current pose \(\[250.0, 200.0, 150.0\] mm\) to pose 3 of "
                                        r"the plan is 200.0 mm, above rig.limits.max_step_mm = 100"):
        check_start(_T([0, 0, 0], (250.0, 200.0, 150.0)), first, limits, first=3)
    with pytest.raises(PlanError, match=r"the move from the robot's current pose .* to pose 0 of the plan, \d+% of the way"):
        check_start(_T([-28, 20, -40]), _T([-28, -28, 40]), limits, first=0)


def test_plan_file(tmp_path):
    plan = tmp_path / "plan.csv"
    pd.DataFrame({"x": [250.0, 260.0], "y": [0.0, 5.0], "z": [150.0, 155.0], "rx": [0.0, 0.1],
                  "ry": [0.0, 0.0], "rz": [0.0, 0.0]}).to_csv(plan, index=False)
    cfg = compose(small_capture_overrides(tmp_path / "o", n=2) + [f"capture.plan_file={plan}"])
    T = planned_poses(cfg, "test")
    np.testing.assert_allclose(T[1, :3, 3], [260, 5, 155])
    cfg3 = compose(small_capture_overrides(tmp_path / "o", n=3) + [f"capture.plan_file={plan}"])
    with pytest.raises(ConfigError, match=r"capture.sessions.test.n_frames: 3 but .*plan.csv holds 2 poses"):
        planned_poses(cfg3, "test")
    plan.write_text("a,b\n1,2\n")
    with pytest.raises(ArtifactError, match=r"plan.csv: missing column"):
        planned_poses(cfg, "test")


def test_short_path_order_keeps_the_poses_and_shortens_the_moves(rng):
    from eegexp.capture.planning import short_path_order
    from eegexp.stages.capture import planned_poses

    p = rng.uniform(-250, 250, (60, 3))
    o = short_path_order(p)
    assert o[0] == 0 and sorted(o) == list(range(60))

    def length(order):
        return float(np.linalg.norm(np.diff(p[order], axis=0), axis=1).sum())

    assert length(o) < 0.5 * length(np.arange(60))
    # a 2-opt local optimum: no reversal of a stretch (the start fixed, the end free) is shorter
    best = length(o)
    for i in range(1, 60):
        for k in range(i + 1, 60):
            q = o.copy()
            q[i : k + 1] = q[i : k + 1][::-1]
            assert length(q) >= best - 1e-6
    cfg = compose(["capture.order=short_path", "capture.sessions.train.n_frames=30"])
    T = planned_poses(cfg, "train")
    T0 = planned_poses(compose(["capture.sessions.train.n_frames=30"]), "train")
    np.testing.assert_allclose(T[0], T0[0])  # the home pose stays first (the frame to annotate)
    assert sorted(map(tuple, np.round(T[:, :3, 3], 6))) == sorted(map(tuple, np.round(T0[:, :3, 3], 6)))
