"""Pose planning and the plan checks (eegexp/planning.py)."""


import numpy as np
import pandas as pd
import pytest

from eegexp import geometry as geo
from eegexp.config import compose
from eegexp.errors import ArtifactError, PlanError
from eegexp.planning import check_plan, plan_session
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
    with pytest.raises(PlanError, match="step from pose 0 to 1 is 300.0 mm"):
        check_plan(far, cfg2.rig.limits)
    bad = far.copy()
    bad[1, 0, 3] = np.nan
    with pytest.raises(PlanError, match="pose 1 has non-finite"):
        check_plan(bad, limits)


def test_plan_file(tmp_path):
    plan = tmp_path / "plan.csv"
    pd.DataFrame({"x": [250.0, 260.0], "y": [0.0, 5.0], "z": [150.0, 155.0], "rx": [0.0, 0.1],
                  "ry": [0.0, 0.0], "rz": [0.0, 0.0]}).to_csv(plan, index=False)
    cfg = compose(small_capture_overrides(tmp_path / "o", n=2) + [f"capture.plan_file={plan}"])
    T = plan_session(cfg, "test")
    np.testing.assert_allclose(T[1, :3, 3], [260, 5, 155])
    cfg3 = compose(small_capture_overrides(tmp_path / "o", n=3) + [f"capture.plan_file={plan}"])
    with pytest.raises(Exception, match="holds 2 poses"):
        plan_session(cfg3, "test")
    plan.write_text("a,b\n1,2\n")
    with pytest.raises(ArtifactError, match=r"plan.csv: missing column"):
        plan_session(cfg, "test")


def test_short_path_order_keeps_the_poses_and_shortens_the_moves(rng):
    from eegexp.planning import plan_session, short_path_order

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
    T = plan_session(cfg, "train")
    T0 = plan_session(compose(["capture.sessions.train.n_frames=30"]), "train")
    np.testing.assert_allclose(T[0], T0[0])  # the home pose stays first (the frame to annotate)
    assert sorted(map(tuple, np.round(T[:, :3, 3], 6))) == sorted(map(tuple, np.round(T0[:, :3, 3], 6)))
