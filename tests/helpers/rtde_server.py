"""A small RTDE server for tests: the controller side of UR's Real-Time Data Exchange protocol.

It speaks the messages of UR's RTDE guide that a receive client uses (protocol version 2):
request protocol version ``V``, controller version ``v``, output setup ``O``, input setup ``I``,
start ``S``, pause ``P`` and data packages ``U``, big-endian, each behind a 3-byte header
(uint16 size including the header, uint8 type). Once started it streams a scripted flange
trajectory: ``pose(t) -> [x, y, z, rx, ry, rz]`` in metres and a rotation vector, as a UR
does, with ``timestamp`` the controller's clock (seconds since the server started).

Failure modes for the tests: ``silent=True`` accepts connections and never answers;
``drop_after_s`` closes the connection that long after streaming started (once, or always);
``stall_after_s`` stops sending data that long after streaming started, the connection left
open (a controller that hangs). With ``armed_later`` both clocks start at :meth:`RTDEServer.arm`
instead, which the command line calls at its n-th ``goto`` (``--fail-at-move``) or at a ``fail``
line on stdin (``--fail-on-request``, which a test's fake camera sends at a frame it names): a
test's failure falls between two frames it names, however slow the machine is (an event, not a time).
"""

from __future__ import annotations

import select
import socket
import struct
import threading
import time
from collections.abc import Callable

PORT = 30004

V_REQUEST_PROTOCOL_VERSION = ord("V")
V_GET_URCONTROL_VERSION = ord("v")
V_TEXT_MESSAGE = ord("M")
V_DATA_PACKAGE = ord("U")
V_SETUP_OUTPUTS = ord("O")
V_SETUP_INPUTS = ord("I")
V_START = ord("S")
V_PAUSE = ord("P")

# RTDE output variables a client may ask for, with their types (UR's RTDE guide)
TYPES = {
    "timestamp": "DOUBLE", "actual_TCP_pose": "VECTOR6D", "target_TCP_pose": "VECTOR6D",
    "actual_TCP_speed": "VECTOR6D", "target_TCP_speed": "VECTOR6D", "actual_TCP_force": "VECTOR6D",
    "actual_q": "VECTOR6D", "actual_qd": "VECTOR6D", "target_q": "VECTOR6D", "target_qd": "VECTOR6D",
    "target_qdd": "VECTOR6D", "target_current": "VECTOR6D", "target_moment": "VECTOR6D",
    "actual_current": "VECTOR6D", "joint_control_output": "VECTOR6D", "joint_temperatures": "VECTOR6D",
    "actual_joint_voltage": "VECTOR6D", "actual_tool_accelerometer": "VECTOR3D",
    "actual_execution_time": "DOUBLE", "robot_mode": "INT32", "joint_mode": "VECTOR6INT32",
    "safety_mode": "INT32", "safety_status": "INT32", "speed_scaling": "DOUBLE",
    "target_speed_fraction": "DOUBLE", "actual_momentum": "DOUBLE", "actual_main_voltage": "DOUBLE",
    "actual_robot_voltage": "DOUBLE", "actual_robot_current": "DOUBLE",
    "actual_digital_input_bits": "UINT64", "actual_digital_output_bits": "UINT64", "runtime_state": "UINT32",
    "robot_status_bits": "UINT32", "safety_status_bits": "UINT32", "standard_analog_input0": "DOUBLE",
    "standard_analog_input1": "DOUBLE", "standard_analog_output0": "DOUBLE", "standard_analog_output1": "DOUBLE",
    "ft_raw_wrench": "VECTOR6D", "payload": "DOUBLE", "payload_cog": "VECTOR3D", "payload_inertia": "VECTOR6D",
    "output_bit_registers0_to_31": "UINT32", "output_bit_registers32_to_63": "UINT32",
    "speed_scaling_combined": "DOUBLE",
}
TYPES.update({f"output_int_register_{i}": "INT32" for i in range(48)})
TYPES.update({f"output_double_register_{i}": "DOUBLE" for i in range(48)})
FORMATS = {"DOUBLE": "d", "UINT32": "I", "INT32": "i", "UINT64": "Q", "UINT8": "B", "BOOL": "?",
           "VECTOR6D": "6d", "VECTOR3D": "3d", "VECTOR6INT32": "6i", "VECTOR6UINT32": "6I"}
# values of the state variables a client reads at start (a robot that is on, running, normal)
STATE = {"robot_mode": 7, "safety_mode": 1, "safety_status": 1, "runtime_state": 2, "speed_scaling": 1.0,
         "target_speed_fraction": 1.0, "speed_scaling_combined": 1.0, "robot_status_bits": 0b11,
         "safety_status_bits": 1}


class RTDEServer:
    """``with RTDEServer(pose_fn) as srv:`` serves 127.0.0.1:``port`` in a thread."""

    def __init__(self, pose: Callable[[float], list[float]], port: int = PORT, frequency: float = 125.0,
                 major_version: int = 3, silent: bool = False, drop_after_s: float | None = None,
                 drop_always: bool = False, stall_after_s: float | None = None, armed_later: bool = False):
        self.pose, self.port, self.frequency = pose, port, frequency
        # when the failure clocks start: at the stream's start, or (armed_later) at arm()
        self.armed_since: float | None = None if armed_later else float("-inf")
        self.stall_after_s = stall_after_s
        self.stalled = threading.Event()
        self.version = (major_version, 15, 7, 106331)
        self.silent, self.drop_after_s, self.drop_always = silent, drop_after_s, drop_always
        self.t0 = time.monotonic()
        self.connections = 0
        self.drops = 0
        self.requested: list[str] = []
        self.samples: list[tuple[float, list[float]]] = []  # what was served: (controller time, pose)
        self._stop = threading.Event()
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._sock.bind(("127.0.0.1", port))
        self._sock.listen(4)
        self._sock.settimeout(0.1)
        self._threads: list[threading.Thread] = []

    def controller_time(self) -> float:
        return time.monotonic() - self.t0

    def arm(self) -> None:
        """Start the failure clocks now."""
        self.armed_since = time.monotonic()

    # --- lifecycle ---------------------------------------------------------------------------

    def __enter__(self):
        t = threading.Thread(target=self._accept, daemon=True)
        t.start()
        self._threads.append(t)
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2)
        self._sock.close()

    def _accept(self) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = self._sock.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            self.connections += 1
            t = threading.Thread(target=self._serve, args=(conn,), daemon=True)
            t.start()
            self._threads.append(t)

    # --- one client --------------------------------------------------------------------------

    def _serve(self, conn: socket.socket) -> None:
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        buf = b""
        recipe: list[str] = []
        streaming_since = None
        next_t = 0.0
        try:
            while not self._stop.is_set():
                wait = 0.05 if streaming_since is None else max(0.0, next_t - time.monotonic())
                if select.select([conn], [], [], wait)[0]:
                    data = conn.recv(4096)
                    if not data:
                        return
                    buf += data
                while len(buf) >= 3 and not self.silent:
                    size, kind = struct.unpack(">HB", buf[:3])
                    if len(buf) < size:
                        break
                    payload, buf = buf[3:size], buf[size:]
                    reply, started = self._reply(kind, payload, recipe)
                    if reply is not None:
                        conn.sendall(reply)
                    if started is True:
                        streaming_since, next_t = time.monotonic(), time.monotonic()
                    elif started is False:
                        streaming_since = None
                if streaming_since is None:
                    continue
                armed = self.armed_since
                since = None if armed is None else max(streaming_since, armed)
                if since is not None and self.drop_after_s is not None and time.monotonic() - since > self.drop_after_s \
                        and (self.drop_always or self.drops == 0):
                    self.drops += 1
                    return  # the robot's connection is lost
                if since is not None and self.stall_after_s is not None and time.monotonic() - since > self.stall_after_s:
                    self.stalled.set()  # the connection stays open; nothing more is sent
                    streaming_since = None
                    continue
                if time.monotonic() >= next_t:
                    conn.sendall(self._data(recipe))
                    next_t = max(next_t + 1.0 / self.frequency, time.monotonic() - 0.5 / self.frequency)
        except (BrokenPipeError, ConnectionResetError):
            return
        finally:
            conn.close()

    @staticmethod
    def _msg(kind: int, payload: bytes) -> bytes:
        return struct.pack(">HB", len(payload) + 3, kind) + payload

    def _reply(self, kind: int, payload: bytes, recipe: list[str]):
        if kind == V_REQUEST_PROTOCOL_VERSION:
            (version,) = struct.unpack(">H", payload[:2])
            return self._msg(kind, struct.pack(">B", 1 if version in (1, 2) else 0)), None
        if kind == V_GET_URCONTROL_VERSION:
            return self._msg(kind, struct.pack(">IIII", *self.version)), None
        if kind == V_SETUP_OUTPUTS:
            # protocol 2: a double (the frequency) first; ur_rtde ends the list with a comma
            names = [n for n in payload[8:].decode().split(",") if n]
            self.requested = names
            recipe[:] = names
            types = [TYPES.get(n, "NOT_FOUND") for n in names]
            return self._msg(kind, struct.pack(">B", 1) + ",".join(types).encode()), None
        if kind == V_SETUP_INPUTS:
            names = [n for n in payload.decode().split(",") if n]
            return self._msg(kind, struct.pack(">B", 2) + ",".join("IN_USE" for _ in names).encode()), None
        if kind == V_START:
            return self._msg(kind, struct.pack(">B", 1)), True
        if kind == V_PAUSE:
            return self._msg(kind, struct.pack(">B", 1)), False
        return None, None  # data packages of inputs, text messages: nothing to answer

    def _data(self, recipe: list[str]) -> bytes:
        t = self.controller_time()
        pose = list(map(float, self.pose(t)))
        self.samples.append((t, pose))
        out = struct.pack(">B", 1)
        for name in recipe:
            fmt = FORMATS[TYPES[name]]
            if name == "timestamp":
                vals = [t]
            elif name in ("actual_TCP_pose", "target_TCP_pose"):
                vals = pose
            else:
                v = STATE.get(name, 0)
                n = int(fmt[0]) if fmt[0].isdigit() else 1
                vals = [v] * n
            out += struct.pack(">" + fmt, *vals)
        return self._msg(V_DATA_PACKAGE, out)


# --- as a process: ur-rtde's constructors hold the GIL while they wait for the controller, so
# a server in the test's own process would never get to answer them --------------------------

def circle(t: float) -> list[float]:
    """A scripted flange trajectory (m, rotation vector): a 50 mm circle with a turning wrist."""
    import math

    return [0.25 + 0.05 * math.cos(t), 0.05 * math.sin(t), 0.15 + 0.01 * t, 0.0, 0.0, 0.2 * math.sin(0.5 * t)]


class Follow:
    """A flange that goes where it is told (lines ``goto x y z rx ry rz`` on stdin, UR units), as a
    robot does: it travels there at ``speed`` (m/s, the rotation vector at ``speed`` rad/s), then
    overshoots and rings about the target, decaying with ``settle_tau_s``, before it comes to rest."""

    def __init__(self, start, speed: float = 1.0, overshoot_m: float = 0.003, settle_tau_s: float = 0.08,
                 ring_hz: float = 6.0):
        self.a = self.b = list(start)
        self.t_a, self.travel_s = 0.0, 0.0
        self.speed, self.overshoot, self.tau, self.ring_hz = speed, overshoot_m, settle_tau_s, ring_hz
        self.lock = threading.Lock()

    def goto(self, t: float, target) -> None:
        import math

        with self.lock:
            a = self._at(t)
            self.a, self.b, self.t_a = a, list(target), t
            self.travel_s = max(math.dist(a[:3], target[:3]), math.dist(a[3:], target[3:])) / self.speed

    def __call__(self, t: float) -> list[float]:
        with self.lock:
            return self._at(t)

    def _at(self, t: float) -> list[float]:
        import math

        dt = t - self.t_a
        if dt < self.travel_s:
            s = dt / self.travel_s
            return [x + s * (y - x) for x, y in zip(self.a, self.b)]
        d = [y - x for x, y in zip(self.a[:3], self.b[:3])]
        n = math.hypot(*d)
        ring = self.overshoot * math.exp(-(dt - self.travel_s) / self.tau) * math.cos(2 * math.pi * self.ring_hz * (dt - self.travel_s))
        off = [ring * c / n for c in d] if n > 1e-9 else [0.0, 0.0, 0.0]
        return [y + o for y, o in zip(self.b, off + [0.0, 0.0, 0.0])]


def main() -> None:
    import argparse
    import sys

    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--mode", choices=["circle", "follow"], default="circle")
    ap.add_argument("--port", type=int, default=PORT)
    ap.add_argument("--silent", action="store_true")
    ap.add_argument("--drop-after", type=float, default=None)
    ap.add_argument("--drop-always", action="store_true")
    ap.add_argument("--stall-after", type=float, default=None)
    ap.add_argument("--fail-on-request", action="store_true",
                    help="the drop's and the stall's clocks start at a 'fail' line on stdin")
    ap.add_argument("--fail-at-move", type=int, default=None,
                    help="follow mode: the drop's and the stall's clocks start at this goto (from 1), not at the stream's start")
    ap.add_argument("--start", type=float, nargs=6, default=[0.25, 0.0, 0.15, 0.0, 0.0, 0.0],
                    help="follow mode: where the flange stands at first (m, rotation vector)")
    a = ap.parse_args()
    follow = Follow(a.start)
    srv = RTDEServer(circle if a.mode == "circle" else follow, port=a.port, silent=a.silent,
                     drop_after_s=a.drop_after, drop_always=a.drop_always, stall_after_s=a.stall_after,
                     armed_later=a.fail_at_move is not None or a.fail_on_request)
    moves = 0
    with srv:
        print(f"ready {srv.t0!r}", flush=True)
        for line in sys.stdin:  # until the test closes stdin
            parts = line.split()
            if parts[:1] == ["goto"]:
                follow.goto(srv.controller_time(), [float(x) for x in parts[1:7]])
                moves += 1
                if moves == a.fail_at_move:
                    srv.arm()
            elif parts[:1] == ["fail"]:
                srv.arm()
            elif parts[:1] == ["stats"]:
                print(f"stats {srv.connections} {srv.drops} {len(srv.samples)} {int(srv.stalled.is_set())}", flush=True)


if __name__ == "__main__":
    main()
