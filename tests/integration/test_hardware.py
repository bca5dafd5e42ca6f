"""The real-rig backends against ur-rtde's client and an RTDE server; replay through Snakemake."""

import functools
import re
import subprocess
import sys
import time

import numpy as np
import pandas as pd
import pytest

from eegexp.capture.rig.base import Camera, Frame
from eegexp.capture.rig.ur import PoseLog, RigError, T_from_ur, URRobot, interpolate_poses, probe_rtde, ur_from_T
from eegexp.config.composition import compose
from eegexp.core import geometry as geo
from eegexp.core.camera import PinholeCamera, RGBDCamera
from eegexp.core.errors import ConfigError, PlanError
from tests.helpers import ROOT, snakemake
from tests.helpers.rtde_server import circle

pytest.importorskip("rtde_receive", reason="ur-rtde is not installed (pip install -e '.[robot]')")

# the RTDE test servers listen on UR's fixed port: every test of this module on one pytest-xdist worker
pytestmark = pytest.mark.xdist_group("rtde")

UR = ["rig=ur_kinect", "rig.robot.host=127.0.0.1", "rig.robot.connect_timeout_s=1.0"]


@pytest.fixture
def rtde_server():
    """Start ``python -m tests.rtde_server`` with flags; returns its controller clock's zero (monotonic)."""
    procs = []

    def start(*flags):
        p = subprocess.Popen([sys.executable, "-m", "tests.helpers.rtde_server", *flags], cwd=ROOT, stdin=subprocess.PIPE,
                             stdout=subprocess.PIPE, text=True)
        procs.append(p)
        line = p.stdout.readline()
        assert line.startswith("ready"), line
        return p, float(line.split()[1])

    yield start
    for p in procs:
        p.stdin.close()
        try:
            p.wait(5)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def robot_cfg(*extra):
    return compose(UR + list(extra)).rig.robot


# --- units and interpolation ----------------------------------------------------------------


def test_ur_units_convert_at_the_backend_only(rng):
    pose_m = [0.31, -0.12, 0.205, 0.1, -2.9, 0.3]
    T = T_from_ur(pose_m)
    np.testing.assert_allclose(T[:3, 3], [310.0, -120.0, 205.0])
    from scipy.spatial.transform import Rotation

    np.testing.assert_allclose(T[:3, :3], Rotation.from_rotvec(pose_m[3:]).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(ur_from_T(T), pose_m, atol=1e-12)


def test_pose_interpolation_linear_and_slerp():
    from scipy.spatial.transform import Rotation

    t = np.array([0.0, 0.1, 0.2])
    R = Rotation.from_rotvec([[0, 0, 0], [0, 0, 0.4], [0, 0.2, 0.4]])
    T = geo.make_T(R.as_matrix(), np.array([[0.0, 0, 0], [10, 0, 0], [10, 20, 0]]))
    q = np.array([0.05, 0.15, 0.2, 0.26, -0.01])
    out, ok = interpolate_poses(t, T, q, max_gap_s=0.1)
    assert ok.tolist() == [True, True, True, False, False]
    np.testing.assert_allclose(out[0, :3, 3], [5, 0, 0])
    np.testing.assert_allclose(out[1, :3, 3], [10, 10, 0])
    # rotation halfway along the geodesic between the two samples (independent: scipy's own slerp formula)
    half = R[0] * Rotation.from_rotvec(0.5 * (R[0].inv() * R[1]).as_rotvec())
    np.testing.assert_allclose(out[0, :3, :3], half.as_matrix(), atol=1e-12)
    # a gap in the stream longer than allowed drops the frames inside it
    _, ok = interpolate_poses(np.array([0.0, 0.5]), T[:2], np.array([0.25]), max_gap_s=0.1)
    assert not ok[0]


# --- connecting ------------------------------------------------------------------------------


def test_a_silent_peer_times_out_with_host_and_port(rtde_server):
    rtde_server("--silent")
    t = time.monotonic()
    with pytest.raises(RigError, match=r"127\.0\.0\.1:30004 accepted the connection but gave no RTDE answer within 0\.5 s"):
        probe_rtde("127.0.0.1", 0.5)
    assert time.monotonic() - t >= 0.45  # it waited for the answer as long as asked (no upper bound: a busy box)

    def never(*a, **k):
        raise AssertionError("ur-rtde's constructor must not be reached on a silent peer")

    with pytest.raises(RigError, match="gave no RTDE answer"):
        URRobot(robot_cfg(), time.monotonic(), move=False, receive_cls=never)


def test_a_controller_that_answers_but_streams_nothing_times_out(rtde_server):
    """ur-rtde's constructor (and its reconnect) would wait for a first data package for good."""
    rtde_server("--stall-after", "0")  # the handshake answered, the stream started, no package sent

    def never(*a, **k):
        raise AssertionError("ur-rtde's constructor must not be reached on a controller that sends nothing")

    with pytest.raises(RigError, match=r"127\.0\.0\.1:30004 answered the RTDE handshake but streamed no data "
                                       r"within 0\.5 s"):
        URRobot(robot_cfg("rig.robot.connect_timeout_s=0.5"), time.monotonic(), move=False, receive_cls=never)


def test_no_controller_names_host_and_port():
    with pytest.raises(RigError, match=r"cannot connect to 127\.0\.0\.1:30004: Connection refused"):
        probe_rtde("127.0.0.1", 0.5)


def test_receive_path_logs_the_served_poses_in_mm_at_their_times(rtde_server):
    _, server_t0 = rtde_server("--mode", "circle")
    t0 = time.monotonic()
    robot = URRobot(robot_cfg(), t0, move=False)  # ur-rtde's real RTDEReceiveInterface
    try:
        assert robot.version[0] == 3
        got = []
        for _ in range(40):
            T, t = robot.fresh_pose()
            got.append((T, t, robot._last_ctrl))  # the controller time of the sample it gave
        clock = robot.clock()
    finally:
        robot.close()
    for T, _t, t_ctrl in got:  # each pose is the one served at its controller time, in mm (exact: no timing)
        np.testing.assert_allclose(T[:3, 3], 1000 * np.array(circle(t_ctrl)[:3]), atol=1e-6)
        np.testing.assert_allclose(geo.T_to_pose(T)[3:], circle(t_ctrl)[3:], atol=1e-9)
    assert len({t_ctrl for *_, t_ctrl in got}) == 40  # a stream of fresh samples, not one sample again
    # the session clock maps onto the controller's by the smallest delay seen: never early (the
    # controller's zero is the server's start), late by that delay (bounded loosely: a busy machine)
    late = (t0 - clock["controller_minus_session_s"]) - server_t0
    assert 0 <= late < 0.25, late
    shift = clock["controller_minus_session_s"]
    for _, t, t_ctrl in got:  # a pose's session time, mapped back, is its controller time (or later by
        assert t_ctrl - 1e-9 <= t + shift <= t_ctrl + clock["mapping_moved_s"] + 1e-9  # how far the mapping moved)


def _wait_for(predicate, what: str, timeout_s: float = 120.0):
    """Wait for an event (polling); the timeout only guards against a hang, it is not a bound."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, f"gave up waiting for {what}"
        time.sleep(0.01)


def test_a_dropped_connection_is_reconnected_or_stopped_cleanly(rtde_server):
    p, _ = rtde_server("--mode", "circle", "--drop-after", "0.3")
    robot = URRobot(robot_cfg("rig.robot.reconnect_attempts=2"), time.monotonic(), move=False)
    log = PoseLog(robot).start()
    _wait_for(lambda: log.reconnects == 1, "the reconnect")
    n = len(log.t)
    _wait_for(lambda: len(log.t) > n + 20, "poses after the reconnect")
    log.stop()
    shift = robot.clock()["controller_minus_session_s"]
    robot.close()
    assert log.error is None and log.reconnects == 1
    assert np.all(np.diff(log.t) > 0)  # one stream in order, before and after the drop
    # the poses after the reconnect are the served trajectory still (the clock mapping carried over)
    for T, t in zip(log.T[n:], log.t[n:]):
        np.testing.assert_allclose(T[:3, 3], 1000 * np.array(circle(t + shift)[:3]), atol=1.0 + 52 * robot.clock()["mapping_moved_s"])
    p.stdin.close()
    p.wait(30)
    rtde_server("--mode", "circle", "--drop-after", "0.2", "--drop-always")
    robot = URRobot(robot_cfg("rig.robot.reconnect_attempts=1"), time.monotonic(), move=False)
    log = PoseLog(robot).start()
    assert log.failed.wait(120), "the lost connection was never given up on"
    log.stop()
    robot.close()
    assert log.error.startswith("the RTDE connection to 127.0.0.1:30004 was lost (1 reconnects, "
                                "rig.robot.reconnect_attempts = 1)")
    assert len(log.t) > 10  # what was logged before is kept


# --- the control path against a recording fake -------------------------------------------------


class FakeControl:
    """RTDEControlInterface's methods used by the backend; every call is recorded.

    A single-pose ``moveL`` sends the flange there: at once (``FakeReceive``), or, where
    ``follow`` is the RTDE test server in follow mode, as a robot does (it travels, overshoots,
    rings and rests; the receive side sees it through ur-rtde's real client). An asynchronous
    path runs until the camera has given ``path_frames`` frames, or until ``stopL``.
    """

    calls: list = []
    follow = None
    path_frames = 20

    def __init__(self, host, frequency=-1.0):
        self.calls.append(("__init__", host))
        self.path_running = False

    def __getattr__(self, name):
        def record(*args):
            self.calls.append((name, *args))
            return True
        return record

    def moveL(self, *args):
        self.calls.append(("moveL", *args))
        if len(args) == 2 and args[1] is True:  # an asynchronous path
            self.path_running = True
        elif args and isinstance(args[0], list) and not isinstance(args[0][0], list):
            if self.follow is not None:
                self.follow.stdin.write("goto " + " ".join(map(repr, args[0])) + "\n")
                self.follow.stdin.flush()
            else:
                FakeReceive.pose = list(args[0])
        return True

    def stopL(self, *args):
        self.calls.append(("stopL", *args))
        self.path_running = False
        return True

    def getAsyncOperationProgress(self):
        return 0 if self.path_running and FakeCamera.grabs < self.path_frames else -1


class FakeReceive:
    pose = [0.25, 0.0, 0.15, 0.0, 0.0, 0.0]

    def __init__(self, host, frequency=-1.0, variables=()):
        self.t0 = time.monotonic()

    def getTimestamp(self):
        return time.monotonic() - self.t0

    def getActualTCPPose(self):
        return list(self.pose)

    def isConnected(self):
        return True

    def disconnect(self):
        FakeControl.calls.append(("receive.disconnect",))


class FakeCamera(Camera):
    """Frames of a fixed pattern. ``watch=True``: at each grab it also records where the flange is
    then, through a receive connection of its own (what the camera really sees). ``fail_server_at``:
    at that grab, the RTDE server process ``server`` (started with --fail-on-request) is told to fail."""

    grabs = 0
    seen: list = []

    def __init__(self, cfg, session, clock_t0, fail_at=None, interrupt_at=None, period_s=0.0, watch=False,
                 fail_server_at=None, server=None):
        cam = PinholeCamera(32, 24, 30.0, 30.0, 15.5, 11.5)
        self.model = RGBDCamera(cam, cam, np.eye(4), name="fake")
        self.clock_t0, self.fail_at, self.interrupt_at, self.period_s, self.n = clock_t0, fail_at, interrupt_at, period_s, 0
        self.fail_server_at, self.server = fail_server_at, server
        self.watch = None
        if watch:
            import rtde_receive

            self.watch = rtde_receive.RTDEReceiveInterface("127.0.0.1", -1.0, ["timestamp", "actual_TCP_pose"])

    def grab(self):
        self.n += 1
        FakeCamera.grabs += 1
        if self.n == self.fail_at:
            raise RuntimeError("camera unplugged")
        if self.n == self.interrupt_at:
            raise KeyboardInterrupt
        if self.n == self.fail_server_at:
            self.server.stdin.write("fail\n")
            self.server.stdin.flush()
        if self.watch is not None:
            t = self.watch.getTimestamp()
            while self.watch.getTimestamp() == t:  # a sample from after the grab began
                time.sleep(0.001)
            FakeCamera.seen.append(T_from_ur(self.watch.getActualTCPPose()))
        time.sleep(self.period_s)
        t = time.monotonic() - self.clock_t0
        return Frame(np.full((24, 32, 3), self.n % 255, np.uint8), np.full((24, 32), 900, np.uint16), t, t)

    def close(self):
        if self.watch is not None:
            self.watch.disconnect()


@pytest.fixture
def fake_ur(monkeypatch):
    """rig=ur_kinect with the fakes: ``use(receive=None, **camera)`` (None: ur-rtde's real receive;
    ``follow``: the RTDE server process in follow mode that moveL drives)."""
    import eegexp.capture.acquisition as acquisition
    import eegexp.capture.rig.hardware as hw
    import eegexp.capture.rig.ur as ur

    FakeControl.calls = []
    FakeReceive.pose = [0.25, 0.0, 0.15, 0.0, 0.0, 0.0]
    FakeCamera.grabs, FakeCamera.seen = 0, []
    monkeypatch.setattr(FakeControl, "follow", None)
    monkeypatch.setattr(FakeControl, "path_frames", 20)
    real = hw.make_ur_rig

    def use(receive=FakeReceive, probe=True, follow=None, path_frames=20, **camera):
        if probe:
            monkeypatch.setattr(ur, "probe_rtde", lambda host, timeout: (3, 15, 7, 0))
        FakeControl.follow, FakeControl.path_frames = follow, path_frames
        FakeControl.calls.clear()  # each rig made from here on records afresh
        monkeypatch.setitem(acquisition.RIG_BACKENDS, "ur", functools.partial(
            real, receive_cls=receive, control_cls=FakeControl,
            camera_factory=functools.partial(FakeCamera, **camera)))
        return FakeControl.calls

    return use


def test_stop_and_go_commands_the_plan_in_metres(tmp_path, fake_ur):
    from eegexp.stages.capture import capture, planned_poses

    calls = fake_ur()
    cfg = compose(UR + ["session=test", "capture.sessions.test.n_frames=4", f"out_dir={tmp_path}",
                        "rig.robot.settle_s=0", "rig.robot.speed_mm_s=120", "rig.robot.acceleration_mm_s2=500"])
    capture(cfg, progress=False)
    plan = planned_poses(cfg, "test")
    moves = [c for c in calls if c[0] == "moveL"]
    assert len(moves) == 4
    for (_, pose, v, a), T in zip(moves, plan):
        np.testing.assert_allclose(pose[:3], T[:3, 3] / 1000.0)  # metres
        assert v == pytest.approx(0.12) and a == pytest.approx(0.5)
    assert ("setTcp", [0.0] * 6) in calls  # the logged pose is the flange's
    names = [c[0] for c in calls]
    assert names.index("stopL") > names.index("moveL") and names[-3:] == ["stopScript", "disconnect", "receive.disconnect"]
    frames = pd.read_csv(tmp_path / "frames.csv")
    np.testing.assert_allclose(frames[["x", "y", "z"]].to_numpy(), plan[:, :3, 3], atol=1e-6)  # mm
    rig = pd.read_json(tmp_path / "rig.json", typ="series")
    assert rig["backend"] == "ur" and rig["robot"] == "127.0.0.1:30004"


def test_safety_refuses_bad_plans_before_any_call(tmp_path, fake_ur, capsys):
    from eegexp.stages.capture import capture

    calls = fake_ur()
    base = UR + ["session=test", "capture.sessions.test.n_frames=5", f"out_dir={tmp_path}"]
    with pytest.raises(PlanError, match="leaves rig.limits.workspace"):
        capture(compose(base + ["capture.workspace.size=[900,500,300]"]), progress=False)
    with pytest.raises(PlanError, match="above rig.limits.max_step_mm = 50"):
        capture(compose(base + ["rig.limits.max_step_mm=50"]), progress=False)
    with pytest.raises(PlanError, match="beyond rig.limits.orientation.limits_deg"):
        capture(compose(base + ["rig.limits.orientation.limits_deg=[5,5,5]"]), progress=False)
    with pytest.raises(ConfigError, match="rig.robot.speed_mm_s: 300 is above the cap"):
        compose(base + ["rig.robot.speed_mm_s=300"])
    with pytest.raises(ConfigError, match="rig.robot.acceleration_mm_s2: 2000 is above the cap"):
        compose(base + ["rig.robot.acceleration_mm_s2=2000"])
    assert capture(compose(base + ["capture.dry_run=true"]), progress=False) is None
    out = capsys.readouterr().out
    assert "dry run: 5 poses of session test passed the safety checks" in out and "nothing moved" in out
    assert calls == [] and not (tmp_path / "journal.jsonl").exists()


def test_an_error_during_capture_stops_the_robot_and_keeps_the_frames(tmp_path, fake_ur):
    from eegexp.stages.capture import capture

    calls = fake_ur(fail_at=3)
    cfg = compose(UR + ["session=test", "capture.sessions.test.n_frames=5", f"out_dir={tmp_path}", "rig.robot.settle_s=0"])
    with pytest.raises(RuntimeError, match="camera unplugged"):
        capture(cfg, progress=False)
    names = [c[0] for c in calls]
    third_move = [i for i, n in enumerate(names) if n == "moveL"][2]
    assert names.count("moveL") == 3 and names[third_move + 1] == "stopL"  # stopped at once
    assert len((tmp_path / "journal.jsonl").read_text().splitlines()) == 1 + 2  # frames 0 and 1 kept
    calls.clear()
    fake_ur()  # the camera is back
    capture(cfg, progress=False)  # a rerun resumes at frame 2
    assert sum(c[0] == "moveL" for c in calls) == 3
    assert pd.read_csv(tmp_path / "frames.csv")["frame"].tolist() == [0, 1, 2, 3, 4]


CONTINUOUS = ["session=test", "capture.sessions.test.n_frames=3", "capture.mode=continuous",
              "capture.continuous.frame_period_s=0", "capture.continuous.max_pose_gap_s=5.0",
              "rig.robot.settle_s=0", "rig.robot.settle_tolerance_mm=1000", "rig.robot.stall_timeout_s=10"]  # the circle never stops


def test_continuous_capture_interpolates_the_served_pose_stream(tmp_path, fake_ur, rtde_server):
    """Continuous mode with ur-rtde's real receive client: the robot moves (the RTDE server's scripted
    circle), frames stream, and each frame's pose is the served pose at the frame's time, in mm."""
    import json

    from eegexp.stages.capture import capture

    rtde_server("--mode", "circle")
    fake_ur(receive=None, probe=False, period_s=0.02, path_frames=25)
    capture(compose(UR + CONTINUOUS + [f"out_dir={tmp_path}"]), progress=False)
    frames = pd.read_csv(tmp_path / "frames.csv")
    head = json.loads((tmp_path / "journal.jsonl").read_text().splitlines()[0])
    assert head["complete"] and not head["interrupted"] and head["error"] is None
    assert len(frames) + head["dropped"] == 25  # every frame grabbed while the path ran
    assert head["dropped"] == 0 and (tmp_path / "frames" / f"{len(frames) - 1:06d}_depth.png").exists()
    clock = json.loads((tmp_path / "rig.json").read_text())["clock"]
    # a pose stamped early may be late by as much as the clock mapping moved since (a busy machine
    # moves it more): the circle runs at 51 mm/s and turns the wrist at up to 0.1 rad/s
    late = clock["mapping_moved_s"]
    for r in frames.itertuples():
        expect = np.array(circle(r.t_pose + clock["controller_minus_session_s"]))
        np.testing.assert_allclose([r.x, r.y, r.z], 1000 * expect[:3], atol=0.2 + 52 * late)
        assert abs(r.rz - expect[5]) < 2e-3 + 0.1 * late
    with pytest.raises(ConfigError, match="capture.mode: continuous needs a robot"):
        compose(["capture.mode=continuous"])


def test_ctrl_c_in_continuous_capture_stops_first_then_saves(tmp_path, fake_ur, rtde_server):
    import json

    from eegexp.stages.capture import capture

    rtde_server("--mode", "circle")
    calls = fake_ur(receive=None, probe=False, period_s=0.02, interrupt_at=8, path_frames=10**6)
    cfg = compose(UR + CONTINUOUS + [f"out_dir={tmp_path}"])
    with pytest.raises(KeyboardInterrupt):
        capture(cfg, progress=False)
    names = [c[0] for c in calls]
    assert names[names.index("moveL", names.index("moveL") + 1) + 1] == "stopL"  # the path, then at once the stop
    assert len(pd.read_csv(tmp_path / "frames.csv")) == 7  # the frames before Ctrl-C
    assert json.loads((tmp_path / "journal.jsonl").read_text().splitlines()[0])["interrupted"]
    calls.clear()
    fake_ur(receive=None, probe=False)
    capture(cfg, progress=False)  # a rerun keeps the saved session, moves nothing
    assert [c[0] for c in calls if c[0] == "moveL"] == []


def test_a_stall_of_the_pose_stream_stops_the_robot_and_keeps_the_frames(tmp_path, fake_ur, rtde_server):
    """A controller that stops sending poses mid-path, the connection left open: noticed after
    rig.robot.stall_timeout_s, the robot stopped, the frames with a pose kept, and the job fails."""
    import json
    import re

    from eegexp.stages.capture import capture

    # the stall at the 10th frame (not a time into the stream: a busy machine's start-up took longer)
    p, _ = rtde_server("--mode", "circle", "--stall-after", "0", "--fail-on-request")
    calls = fake_ur(receive=None, probe=False, period_s=0.02, path_frames=10**6,  # the path would never end
                    fail_server_at=10, server=p)
    cfg = compose(UR + CONTINUOUS + [f"out_dir={tmp_path}", "rig.robot.stall_timeout_s=0.3",
                                     "capture.continuous.max_pose_gap_s=0.1"])
    with pytest.raises(RigError, match=r"the pose stream from 127\.0\.0\.1:30004 stalled: no new pose for "
                                       r"\d\.\d\d s \(rig\.robot\.stall_timeout_s = 0\.3\).*the robot was stopped; "
                                       r"the \d+ frames before are kept") as e:
        capture(cfg, progress=False)
    assert float(re.search(r"no new pose for (\d\.\d\d) s", str(e.value))[1]) >= 0.3  # not before the timeout
    names = [c[0] for c in calls]
    path = [i for i, n in enumerate(names) if n == "moveL"][1]
    assert "stopL" in names[path:]  # stopped (before the fakes were closed)
    frames = pd.read_csv(tmp_path / "frames.csv")
    head = json.loads((tmp_path / "journal.jsonl").read_text().splitlines()[0])
    assert head["interrupted"] and "stalled" in head["error"]
    assert len(frames) > 0 and head["dropped"] > 0  # frames before the stall kept; those after had no pose
    assert FakeCamera.grabs == len(frames) + head["dropped"]


# --- stop-and-go against the RTDE server's follow mode: a flange that takes time to arrive and rings ------

# the stall limit far above a busy machine's scheduling gaps (1.2 s seen, with two other jobs on 2 cores)
FOLLOW = ["session=test", "capture.sessions.test.n_frames=4", "rig.robot.settle_s=0.1", "rig.robot.settle_tolerance_mm=0.5",
          "rig.robot.settle_timeout_s=30", "rig.robot.stall_timeout_s=10"]


def test_stop_and_go_waits_until_the_flange_has_settled(tmp_path, fake_ur, rtde_server, caplog):
    import logging

    from eegexp.stages.capture import capture, planned_poses

    p, _ = rtde_server("--mode", "follow")
    calls = fake_ur(receive=None, probe=False, follow=p, watch=True)
    cfg = compose(UR + FOLLOW + [f"out_dir={tmp_path}"])
    caplog.set_level(logging.DEBUG, logger="eegexp.capture.rig.ur")
    capture(cfg, progress=False)
    plan = planned_poses(cfg, "test")
    assert sum(c[0] == "moveL" for c in calls) == 4
    frames = pd.read_csv(tmp_path / "frames.csv")
    logged = frames[["x", "y", "z"]].to_numpy()
    assert np.linalg.norm(logged - plan[:, :3, 3], axis=1).max() <= 0.5  # the pose logged with each frame: settled
    # what the camera saw at each grab: the flange at rest there, not passing through on a swing
    seen = np.stack(FakeCamera.seen)[:, :3, 3]
    assert len(seen) == 4 and np.linalg.norm(seen - plan[:, :3, 3], axis=1).max() <= 0.5
    # the settle loop did wait: many samples per move (the flange travels at 1 m/s, then rings)
    waits = [int(m[1]) for m in re.finditer(r"after (\d+) samples", caplog.text)]
    assert len(waits) == 4 and min(waits) > 10


def test_the_first_move_is_refused_from_outside_the_envelope_or_from_far_away(tmp_path, fake_ur, rtde_server):
    from eegexp.stages.capture import capture

    p, _ = rtde_server("--mode", "follow", "--start", "0.25", "0.0", "0.40", "0.0", "0.0", "0.0")  # z 400 mm
    calls = fake_ur(receive=None, probe=False, follow=p)
    with pytest.raises(PlanError, match=r"rig.limits: first move: the robot's current pose \(\[250.0, 0.0, 400.0\] mm\) "
                                        r"at .* leaves rig.limits.workspace along z .* nothing moved"):
        capture(compose(UR + FOLLOW + [f"out_dir={tmp_path / 'a'}"]), progress=False)
    assert "moveL" not in [c[0] for c in calls]
    p.stdin.close()
    p.wait(30)
    # inside, but 200 mm from the plan's first pose, with moves limited to 100 mm
    plan = tmp_path / "plan.csv"
    pd.DataFrame({"x": [250.0, 270.0, 290.0, 300.0], "y": 0.0, "z": 150.0, "rx": 0.0, "ry": 0.0, "rz": 0.0}).to_csv(plan, index=False)
    p, _ = rtde_server("--mode", "follow", "--start", "0.25", "0.2", "0.15", "0.0", "0.0", "0.0")
    calls = fake_ur(receive=None, probe=False, follow=p)
    cfg = compose(UR + FOLLOW + [f"out_dir={tmp_path / 'b'}", f"capture.plan_file={plan}", "rig.limits.max_step_mm=100"])
    with pytest.raises(PlanError, match=r"step from the robot's current pose \(\[250.0, 200.0, 150.0\] mm\) to pose 0 of "
                                        r"the plan is 200.0 mm, above rig.limits.max_step_mm = 100"):
        capture(cfg, progress=False)
    assert "moveL" not in [c[0] for c in calls]
    assert not (tmp_path / "b" / "frames").exists() or not any((tmp_path / "b" / "frames").iterdir())
    # the same plan from a robot standing next to its first pose goes through
    p.stdin.close()
    p.wait(30)
    p, _ = rtde_server("--mode", "follow", "--start", "0.24", "0.0", "0.15", "0.0", "0.0", "0.0")
    calls = fake_ur(receive=None, probe=False, follow=p)
    capture(cfg, progress=False)
    assert len(pd.read_csv(tmp_path / "b" / "frames.csv")) == 4


@pytest.mark.parametrize("failure", ["drop", "stall", "hang"])
def test_a_stream_failure_during_a_stop_and_go_move_stops_the_robot_and_keeps_the_frames(tmp_path, fake_ur, rtde_server,
                                                                                        failure):
    from eegexp.stages.capture import capture, planned_poses

    # a drop: the stall limit above the reconnection's gap (1.1 s seen), so that the drop is what trips;
    # a stall: below ur-rtde's own timeout (about 2.5 s without data), which would drop the connection;
    # a hang: a stall above that timeout. ur-rtde drops the connection, and its reconnect would wait for
    # data for good: the probe before it, which waits connect_timeout_s, finds none, and the connection
    # is lost
    stall = {"drop": "3", "stall": "0.3", "hang": "30"}[failure]
    cfg = compose(UR + FOLLOW + [f"out_dir={tmp_path}", "capture.sessions.test.n_frames=12",
                                 "rig.robot.reconnect_attempts=1", f"rig.robot.stall_timeout_s={stall}"])
    # the failure at the plan's fourth move, the flange standing at its first pose: three frames in, however
    # slow the machine (a failure 2.5 s into the stream found a loaded CI box still before the first frame)
    flags = ["--fail-at-move", "4"] + (["--drop-after", "0", "--drop-always"] if failure == "drop" else ["--stall-after", "0"])
    first = ur_from_T(planned_poses(cfg, "test")[0])
    p, _ = rtde_server("--mode", "follow", "--start", *map(str, first), *flags)
    calls = fake_ur(receive=None, probe=False, follow=p)
    msg = "stalled: no new pose" if failure == "stall" else "the RTDE connection to 127.0.0.1:30004 was lost"
    with pytest.raises(RigError, match=msg):
        capture(cfg, progress=False)
    names = [c[0] for c in calls]
    assert names[-2:] == ["stopScript", "disconnect"]  # stopped, then closed
    last_move = max(i for i, n in enumerate(names) if n == "moveL")
    assert names[last_move + 1] == "stopL"  # the move that failed, then at once the stop
    done = len((tmp_path / "journal.jsonl").read_text().splitlines()) - 1
    assert done == 3 and names.count("moveL") == done + 1  # the frames before the failure are kept
    assert not (tmp_path / "frames.csv").exists()
    if failure == "hang":
        return  # the resume after a failure is the drop's and the stall's, below
    p.stdin.close()
    p.wait(30)
    p, _ = rtde_server("--mode", "follow", "--start", *map(str, _ur_pose(tmp_path, done - 1)))  # where it stopped
    fake_ur(receive=None, probe=False, follow=p)
    # the rerun resumes at the first frame not kept, with the stall limit raised (how long to wait is not part
    # of the capture's plan: FOLLOW's 10 s, above a busy machine's gaps, which 0.3 s was not)
    capture(compose(UR + FOLLOW + [f"out_dir={tmp_path}", "capture.sessions.test.n_frames=12",
                                   "rig.robot.reconnect_attempts=1"]), progress=False)
    assert sum(c[0] == "moveL" for c in calls) == 12 - done
    assert pd.read_csv(tmp_path / "frames.csv")["frame"].tolist() == list(range(12))


def test_a_connection_dropped_once_during_a_move_is_reconnected(tmp_path, fake_ur, rtde_server):
    from eegexp.stages.capture import capture, planned_poses

    p, _ = rtde_server("--mode", "follow", "--drop-after", "0.8")
    fake_ur(receive=None, probe=False, follow=p)
    cfg = compose(UR + FOLLOW + [f"out_dir={tmp_path}", "capture.sessions.test.n_frames=8", "rig.robot.reconnect_attempts=1"])
    capture(cfg, progress=False)
    p.stdin.write("stats\n")
    p.stdin.flush()
    # one drop; four connections: the handshake probe, ur-rtde's client, the probe before the reconnect, the reconnect
    assert p.stdout.readline().split()[1:3] == ["4", "1"]
    frames = pd.read_csv(tmp_path / "frames.csv")
    plan = planned_poses(cfg, "test")
    assert np.linalg.norm(frames[["x", "y", "z"]].to_numpy() - plan[:, :3, 3], axis=1).max() <= 0.5


def _ur_pose(session_dir, frame):
    """The flange pose of a captured frame in UR units (m, rotation vector): where the robot stands."""
    T = geo.pose_to_T(pd.read_json(session_dir / "journal.jsonl", lines=True).iloc[1 + frame]["pose"])
    return ur_from_T(T)


# --- replay ----------------------------------------------------------------------------------------


def test_replay_of_a_simulated_study_runs_the_pipeline_unchanged(study, tmp_path):
    """Sessions recorded by the simulator, replayed through snakemake up to the label quality: the
    frames and poses come through exactly, and the labels match those of the original."""
    r, _ = study
    src = r / "capture"
    out = snakemake(["--cores", "2", "--config", "rig=replay", f"replay_dir={src}", f"paths={{results: {tmp_path}}}",
                     "--", f"{tmp_path}/tiny/labels/quality.csv"])
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    rep = tmp_path / "tiny"
    for s in ("calib", "train", "test"):
        a, b = pd.read_csv(src / s / "frames.csv"), pd.read_csv(rep / "capture" / s / "frames.csv")
        pd.testing.assert_frame_equal(a, b)
        assert pd.read_json(rep / "capture" / s / "rig.json", typ="series")["backend"] == "replay"
    import cv2

    for name in ("000003_color.png", "000003_depth.png"):
        np.testing.assert_array_equal(cv2.imread(str(src / "train" / "frames" / name), cv2.IMREAD_UNCHANGED),
                                      cv2.imread(str(rep / "capture" / "train" / "frames" / name), cv2.IMREAD_UNCHANGED))
    la = pd.read_parquet(r / "labels" / "test.parquet")
    lb = pd.read_parquet(rep / "labels" / "test.parquet")
    np.testing.assert_allclose(la[["u", "v"]].to_numpy(), lb[["u", "v"]].to_numpy(), atol=1e-6)
    q = pd.read_csv(rep / "labels" / "quality.csv").set_index(["target", "reference"])
    assert q.loc[("2d", "manual"), "mae"] < 3.0


def test_missing_optional_camera_library_gives_the_install_command():
    from eegexp.capture.rig.hardware import make_camera

    cfg = compose(UR + ["rig.camera.device=realsense"])
    try:
        import pyrealsense2  # noqa: F401
        pytest.skip("pyrealsense2 is installed here")
    except ImportError:
        pass
    with pytest.raises(RigError, match=r"pip install -e '\.\[realsense\]'"):
        make_camera(cfg, "test", time.monotonic())


def test_an_interrupted_replay_resumes_where_it_stopped(study, tmp_path, monkeypatch):
    import eegexp.capture.rig.hardware as hw
    from eegexp.stages.capture import capture

    r, _ = study
    cfg = compose(["rig=replay", f"replay_dir={r / 'capture'}", "session=test", f"out_dir={tmp_path}"])
    grab = hw.ReplayCamera.grab
    calls = {"n": 0}

    def interrupting(self):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return grab(self)

    monkeypatch.setattr(hw.ReplayCamera, "grab", interrupting)
    with pytest.raises(KeyboardInterrupt):
        capture(cfg, progress=False)
    monkeypatch.setattr(hw.ReplayCamera, "grab", grab)
    capture(cfg, progress=False)  # resumes at frame 2: the robot and the camera replay from there
    pd.testing.assert_frame_equal(pd.read_csv(tmp_path / "frames.csv"), pd.read_csv(r / "capture" / "test" / "frames.csv"))
