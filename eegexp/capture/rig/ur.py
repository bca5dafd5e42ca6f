"""A UR robot (CB3 or e-Series) behind the ``Robot`` interface, over ur-rtde.

Receive: ``rtde_receive.RTDEReceiveInterface`` (flange pose ``getActualTCPPose`` with a zero TCP
offset, the controller's ``timestamp``). Control: ``rtde_control.RTDEControlInterface``
(``moveL`` at the configured speed and acceleration, ``stopL``). The robot speaks metres and
rotation vectors; this module converts to millimetres and 4x4 transforms, and nothing else
in the project sees the robot's units.

Connecting: ur-rtde's constructors block, holding Python's GIL, on a peer that accepts and
never answers, so no thread could time them out. Before handing the host to ur-rtde, an RTDE
handshake of our own (protocol version, controller version) with a socket timeout checks that
a controller answers at all; a silent or absent peer gives one error naming host and port.

Clocks: a pose's time is the controller's ``timestamp`` mapped onto this computer's
monotonic clock by the smallest observed (arrival - controller time), the sample with the
least transport delay, so frames (stamped on arrival here) and poses share one session clock.
"""

from __future__ import annotations

import importlib
import logging
import socket
import struct
import threading
import time

import numpy as np

from ...core import geometry as geo
from ...core.errors import EegexpError
from .base import Robot

log = logging.getLogger("eegexp.capture.rig.ur")

RTDE_PORT = 30004
MM_PER_M = 1000.0


class RigError(EegexpError):
    """The robot or camera refused, failed or could not be reached."""


# --- units: the only place where metres and rotation vectors meet the project ------------------

def T_from_ur(pose) -> np.ndarray:
    """UR pose ``[x, y, z, rx, ry, rz]`` (m, rotation vector) -> ``T_R_EF`` (mm)."""
    p = np.asarray(pose, dtype=float).reshape(-1, 6).copy()
    p[:, :3] *= MM_PER_M
    T = geo.pose_to_T(p)
    return T[0] if np.ndim(pose) == 1 else T


def ur_from_T(T_R_EF: np.ndarray) -> list[float]:
    """``T_R_EF`` (mm) -> UR pose ``[x, y, z, rx, ry, rz]`` (m, rotation vector)."""
    p = geo.T_to_pose(np.asarray(T_R_EF, dtype=float)).reshape(6).copy()
    p[:3] /= MM_PER_M
    return [float(v) for v in p]


def import_optional(module: str, extra: str, what: str):
    """Import an optional hardware library, or fail with the install command."""
    try:
        return importlib.import_module(module)
    except ImportError as e:
        raise RigError(f"{what} needs the Python module {module!r} ({e}); install it with "
                       f"pip install -e '.[{extra}]'") from None


# --- connecting --------------------------------------------------------------------------------

def _recv_exact(sock: socket.socket, n: int) -> bytes:
    out = b""
    while len(out) < n:
        chunk = sock.recv(n - len(out))
        if not chunk:
            raise ConnectionError("connection closed")
        out += chunk
    return out


def _await(sock: socket.socket, kind: str) -> bytes:
    while True:  # skip text messages the controller may send first
        size, got = struct.unpack(">HB", _recv_exact(sock, 3))
        body = _recv_exact(sock, size - 3)
        if got == ord(kind):
            return body


def _request(sock: socket.socket, kind: str, payload: bytes = b"") -> bytes:
    sock.sendall(struct.pack(">HB", len(payload) + 3, ord(kind)) + payload)
    return _await(sock, kind)


def probe_rtde(host: str, timeout_s: float, port: int = RTDE_PORT) -> tuple[int, int, int, int]:
    """An RTDE handshake with a timeout, then one data package of a stream of ``timestamp``: the
    controller's version, or RigError naming host and port.

    ur-rtde's own connect and reconnect wait for a first package without a timeout (and hold
    Python's interpreter while they wait): a controller that answers the handshake but sends no
    data, as one that hangs does, would hang the capture for good where it is handed over unprobed.
    """
    where = f"{host}:{port}"
    try:
        sock = socket.create_connection((host, port), timeout=timeout_s)
    except TimeoutError:
        raise RigError(f"rig.robot.host: no connection to {where} within {timeout_s:g} s (robot on? network?)") from None
    except OSError as e:
        raise RigError(f"rig.robot.host: cannot connect to {where}: {e.strerror or e}") from None
    silent = "accepted the connection but gave no RTDE answer within {t} s (is it a UR controller, is RTDE enabled?)"
    try:
        sock.settimeout(timeout_s)
        if not _request(sock, "V", struct.pack(">H", 2))[:1] == b"\x01":
            raise RigError(f"{where}: the controller refused RTDE protocol version 2")
        version = struct.unpack(">IIII", _request(sock, "v")[:16])
        silent = "answered the RTDE handshake but streamed no data within {t} s (a controller that hangs? restart it)"
        if _request(sock, "O", struct.pack(">d", 125.0) + b"timestamp")[:1] == b"\x00":
            raise RigError(f"{where}: the controller refused an RTDE output recipe of 'timestamp'")
        if _request(sock, "S")[:1] != b"\x01":
            raise RigError(f"{where}: the controller refused to start an RTDE stream")
        _await(sock, "U")
    except TimeoutError:
        raise RigError(f"rig.robot.host: {where} " + silent.format(t=f"{timeout_s:g}")) from None
    except (ConnectionError, OSError) as e:
        raise RigError(f"rig.robot.host: {where} closed the RTDE handshake: {e}") from None
    finally:
        sock.close()
    return version


# --- interpolation of a pose stream ----------------------------------------------------------

def interpolate_poses(t_samples: np.ndarray, T_samples: np.ndarray, t_query: np.ndarray,
                      max_gap_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Poses at ``t_query`` from a stream of samples: translation linear, rotation by slerp.

    A query is valid where a sample lies within ``max_gap_s`` on either side of it (a frame
    between two samples farther apart, or outside the stream, is dropped by the caller).
    Returns ``(T (Q, 4, 4), valid (Q,))``; invalid rows are NaN.
    """
    from scipy.spatial.transform import Rotation, Slerp

    t = np.asarray(t_samples, dtype=float)
    q = np.atleast_1d(np.asarray(t_query, dtype=float))
    out = np.full((len(q), 4, 4), np.nan)
    valid = np.zeros(len(q), bool)
    if len(t) < 2:
        return out, valid
    order = np.argsort(t, kind="stable")
    t, T = t[order], np.asarray(T_samples, dtype=float)[order]
    keep = np.concatenate([[True], np.diff(t) > 0])
    t, T = t[keep], T[keep]
    j = np.searchsorted(t, q, side="left")  # t[j-1] < q <= t[j]
    right = np.where(j < len(t), t[np.clip(j, 0, len(t) - 1)] - q, np.inf)
    left = np.where(j > 0, q - t[np.clip(j - 1, 0, len(t) - 1)], np.inf)
    valid = (right == 0) | ((left <= max_gap_s) & (right <= max_gap_s))
    if not valid.any():
        return out, valid
    slerp = Slerp(t, Rotation.from_matrix(T[:, :3, :3]))
    qq = np.clip(q[valid], t[0], t[-1])
    pos = np.stack([np.interp(qq, t, T[:, k, 3]) for k in range(3)], axis=1)
    out[valid] = geo.make_T(slerp(qq).as_matrix(), pos)
    return out, valid


# --- the robot -----------------------------------------------------------------------------------

# the most one look at the pose stream adds to a stall's wait (s): looks are 1 ms apart; a gap far
# longer is this host not running, not the controller not sending
LOOK_CAP_S = 0.05

class PoseLog:
    """Background logging of the pose stream (continuous capture): every new controller sample,
    through :meth:`URRobot.fresh_pose` (which reconnects a lost connection and notices a stall);
    when that gives up, ``error`` says why and logging stops."""

    def __init__(self, robot: URRobot, period_s: float = 0.002):
        self.robot, self.period_s = robot, period_s
        self.t: list[float] = []
        self.T: list[np.ndarray] = []
        self.error: str | None = None
        self.failed = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True, name="ur-pose-log")

    @property
    def reconnects(self) -> int:
        return self.robot.reconnects

    def start(self) -> PoseLog:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                T, t = self.robot.fresh_pose(self._stop)
            except RigError as e:
                self.error = str(e)
                log.error("%s; pose logging stopped", self.error)
                self.failed.set()
                return
            if T is None:  # stopped while waiting
                return
            self.t.append(t)
            self.T.append(T)
            self._stop.wait(self.period_s)


class URRobot(Robot):
    """``Robot`` for a UR over ur-rtde. ``receive_cls`` / ``control_cls`` default to ur-rtde's
    interfaces (tests pass recording fakes with the same method names)."""

    def __init__(self, rc, clock_t0: float, move: bool = True, receive_cls=None, control_cls=None):
        self.rc = rc  # validated: speed and acceleration within their caps (eegexp/config.py)
        self.where = f"{rc.host}:{RTDE_PORT}"
        self.t0 = clock_t0
        self._offset = np.inf  # host monotonic - controller time, smallest seen
        self._last_ctrl = None  # the controller time of the last sample fresh_pose gave
        self.reconnects = 0
        self.version = probe_rtde(rc.host, rc.connect_timeout_s)
        log.info("UR controller %s at %s", ".".join(map(str, self.version)), self.where)
        if receive_cls is None:
            receive_cls = import_optional("rtde_receive", "robot", "rig.backend=ur").RTDEReceiveInterface
        self.receive = receive_cls(rc.host, float(rc.frequency_hz), ["timestamp", "actual_TCP_pose"])
        self.control = None
        if move:
            if control_cls is None:
                control_cls = import_optional("rtde_control", "robot", "rig.backend=ur").RTDEControlInterface
            self.control = control_cls(rc.host, float(rc.frequency_hz))
            self.control.setTcp([0.0] * 6)  # the pose we log and command is the flange's
        for _ in range(5):  # a first clock offset, from five samples of the stream
            self.fresh_pose()
        self._offset_initial = self._offset

    # receive -----------------------------------------------------------------------------

    def receive_connected(self) -> bool:
        return bool(self.receive.isConnected())

    def reconnect_receive(self) -> None:
        probe_rtde(self.rc.host, self.rc.connect_timeout_s)  # never hand a silent peer to ur-rtde
        if not self.receive.reconnect():
            raise RigError(f"rig.robot.host: reconnecting to {self.where} failed")

    def _ensure_receive(self) -> None:
        """Reconnect a lost receive connection, up to ``rig.robot.reconnect_attempts`` times a session."""
        while not self.receive_connected():
            if self.reconnects >= self.rc.reconnect_attempts:
                raise RigError(f"the RTDE connection to {self.where} was lost ({self.reconnects} reconnects, "
                               f"rig.robot.reconnect_attempts = {self.rc.reconnect_attempts})")
            self.reconnects += 1
            log.warning("RTDE connection to %s lost; reconnecting (%d/%d)", self.where, self.reconnects,
                        self.rc.reconnect_attempts)
            try:
                self.reconnect_receive()
            except RigError as e:
                log.warning("%s", e)
                time.sleep(0.2)

    def _sample(self) -> tuple[np.ndarray, float, float]:
        """The latest sample, its session time and its controller time. ur-rtde updates its values in
        a thread of its own: the timestamp is read before and after the pose, and again where a new
        package came in between, so that a pose never carries the time of another package."""
        for _ in range(100):
            now = time.monotonic()
            t_ctrl = float(self.receive.getTimestamp())
            pose = self.receive.getActualTCPPose()
            if float(self.receive.getTimestamp()) == t_ctrl:
                break
        self._offset = min(self._offset, now - t_ctrl)
        return T_from_ur(pose), t_ctrl + self._offset - self.t0, t_ctrl

    def get_pose(self) -> tuple[np.ndarray, float]:
        """The flange pose the controller reported last (mm) and its time on the session clock (s)."""
        T, t, _ = self._sample()
        return T, t

    def fresh_pose(self, cancel: threading.Event | None = None) -> tuple[np.ndarray | None, float]:
        """The first pose sample newer than the last one this method gave (mm, session clock s).

        A lost connection is reconnected (``rig.robot.reconnect_attempts``); a stream that gives no
        new sample for ``rig.robot.stall_timeout_s`` (a controller that hangs with the connection
        open) is a RigError. ``(None, nan)`` where ``cancel`` is set while waiting.
        """
        waited, looked = 0.0, time.monotonic()
        while cancel is None or not cancel.is_set():
            if not self.receive_connected():
                self._ensure_receive()
                waited, looked = 0.0, time.monotonic()
            T, t, t_ctrl = self._sample()
            if t_ctrl != self._last_ctrl:
                self._last_ctrl = t_ctrl
                return T, t
            # the wait counts the time between two looks up to LOOK_CAP_S: where this host itself stood
            # still (a paused VM, a suspended laptop), the stream had no chance to be looked at
            now = time.monotonic()
            waited, looked = waited + min(now - looked, LOOK_CAP_S), now
            if waited > self.rc.stall_timeout_s:
                raise RigError(f"the pose stream from {self.where} stalled: no new pose for {waited:.2f} s "
                               f"(rig.robot.stall_timeout_s = {self.rc.stall_timeout_s:g}), the last at controller "
                               f"time {t_ctrl:.3f} s")
            time.sleep(0.001)
        return None, float("nan")

    def current_pose(self) -> np.ndarray:
        return self.fresh_pose()[0]

    def clock(self) -> dict:
        """How the controller's clock maps onto the session's (for rig.json): the final mapping, and
        how far it moved since the first samples (a pose stamped early in the session may be late
        by up to that much: the smallest delay seen then was not yet the smallest of the session)."""
        return {"controller_minus_session_s": float(self.t0 - self._offset),
                "mapping_moved_s": float(self._offset_initial - self._offset)}

    # control -----------------------------------------------------------------------------

    def _need_control(self):
        if self.control is None:
            raise RigError("the robot was connected for logging only; it cannot move")
        return self.control

    def move_to(self, T_R_EF: np.ndarray) -> None:
        """moveL to the pose, then wait until the flange has settled there: every fresh sample of the
        stream is looked at (a lost connection is reconnected, a stall is an error) until the flange
        has stayed within ``settle_tolerance_mm`` of the target for ``settle_s`` of controller time
        (a robot that overshoots and rings passes the target several times before it rests)."""
        c = self._need_control()
        target = ur_from_T(T_R_EF)
        if not c.moveL(target, self.rc.speed_mm_s / MM_PER_M, self.rc.acceleration_mm_s2 / MM_PER_M):
            raise RigError(f"the controller refused moveL to {np.round(T_R_EF[:3, 3], 1).tolist()} mm "
                           "(protective stop, or outside its safety limits?)")
        deadline = time.monotonic() + self.rc.settle_timeout_s
        n, inside_since = 0, None
        while True:
            T, t = self.fresh_pose()
            n += 1
            err = float(np.linalg.norm(T[:3, 3] - T_R_EF[:3, 3]))
            if err > self.rc.settle_tolerance_mm:
                inside_since = None
            elif inside_since is None:
                inside_since = t
            if inside_since is not None and t - inside_since >= self.rc.settle_s:
                log.debug("settled at %s mm after %d samples (%.2f mm off)", np.round(T_R_EF[:3, 3], 1).tolist(), n, err)
                return
            if time.monotonic() > deadline:
                raise RigError(f"the flange did not settle at {np.round(T_R_EF[:3, 3], 1).tolist()} mm within "
                               f"{self.rc.settle_timeout_s:g} s ({err:.2f} mm away, rig.robot.settle_tolerance_mm = "
                               f"{self.rc.settle_tolerance_mm:g} for rig.robot.settle_s = {self.rc.settle_s:g})")

    def move_path(self, T_R_EF: np.ndarray) -> None:
        """Start a linear path through the poses without stopping at them (continuous capture)."""
        c = self._need_control()
        v, a = self.rc.speed_mm_s / MM_PER_M, self.rc.acceleration_mm_s2 / MM_PER_M
        path = [[*ur_from_T(T), v, a, 0.0] for T in T_R_EF]
        if not c.moveL(path, True):
            raise RigError("the controller refused the path (protective stop, or outside its safety limits?)")

    def moving(self) -> bool:
        """An asynchronous path is still running."""
        return self.control is not None and self.control.getAsyncOperationProgress() >= 0

    def stop(self) -> None:
        if self.control is not None:
            self.control.stopL(self.rc.max_acceleration_mm_s2 / MM_PER_M)

    def close(self) -> None:
        try:
            if self.control is not None:
                self.control.stopScript()
                self.control.disconnect()
        finally:
            self.receive.disconnect()
