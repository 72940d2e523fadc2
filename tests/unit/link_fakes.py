"""Test helpers for the link tests: a fake autopilot that packs MAVLink with the mavftc dialect.

Not a test module (no ``test_`` prefix); imported by tests/unit/test_link_*.py and the
companion integration tests.
"""

from __future__ import annotations

import math
import socket
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from companion.mavlink.dialect import mavftc
from companion.mavlink.identity import SITL_FLIGHT_CUSTOM_VERSION
from companion.outputs import TlogWriter

HOVER_PWM = 1500.0
#: Where DatagramConnection says a datagram came from unless told otherwise
AUTOPILOT_ADDR = ("127.0.0.1", 14555)


class FakeAutopilot:
    """Builds the bytes an autopilot would send (MAVLink 2, mavftc dialect)."""

    def __init__(self, system_id: int = 1, component_id: int = 1) -> None:
        self.mav = mavftc.MAVLink(None, system_id, component_id)

    def pack(self, msg: Any) -> bytes:
        buf: bytes = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        return buf

    def heartbeat(self, armed: bool = True, autopilot: int = mavftc.MAV_AUTOPILOT_GENERIC) -> bytes:
        base = mavftc.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavftc.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
        return self.pack(mavftc.MAVLink_heartbeat_message(
            mavftc.MAV_TYPE_QUADROTOR, autopilot, base, 0, mavftc.MAV_STATE_ACTIVE, 3))

    def autopilot_version(self, flight_custom_version: Sequence[int] = SITL_FLIGHT_CUSTOM_VERSION) -> bytes:
        """AUTOPILOT_VERSION; by default with the project SITL's signature (what it answers)."""
        return self.pack(mavftc.MAVLink_autopilot_version_message(
            mavftc.MAV_PROTOCOL_CAPABILITY_MAVLINK2, 0, 0, 0, 0, list(flight_custom_version), [0] * 8,
            [0] * 8, 0, 0, 0))

    def attitude(self, t_ms: int, rpy: Sequence[float] = (0.0, 0.0, 0.0),
                 rates: Sequence[float] = (0.0, 0.0, 0.0)) -> bytes:
        return self.pack(mavftc.MAVLink_attitude_message(t_ms, *rpy, *rates))

    def position(self, t_ms: int, xyz: Sequence[float] = (0.0, 0.0, -10.0),
                 vel: Sequence[float] = (0.0, 0.0, 0.0)) -> bytes:
        return self.pack(mavftc.MAVLink_local_position_ned_message(t_ms, *xyz, *vel))

    def servo(self, t_ms: int, pwm: Sequence[float] = (HOVER_PWM,) * 4) -> bytes:
        raw = [int(round(v)) for v in pwm] + [0] * (8 - len(pwm))
        return self.pack(mavftc.MAVLink_servo_output_raw_message((t_ms * 1000) & 0xFFFFFFFF, 0, *raw))

    def actuators(self, t_ms: int, values: Sequence[float]) -> bytes:
        vals = list(values) + [0.0] * (32 - len(values))
        active = (1 << len(values)) - 1
        return self.pack(mavftc.MAVLink_actuator_output_status_message(t_ms * 1000, active, vals))

    def landed(self, state: int) -> bytes:
        return self.pack(mavftc.MAVLink_extended_sys_state_message(0, state))

    def ack(self, command: int, result: int = mavftc.MAV_RESULT_ACCEPTED, target_system: int = 1,
            target_component: int = 191) -> bytes:
        return self.pack(mavftc.MAVLink_command_ack_message(command, result, 0, 0, target_system,
                                                            target_component))

    def frame(self, t_ms: int, pwm: Sequence[float] = (HOVER_PWM,) * 4, **kw: Any) -> list[bytes]:
        """One telemetry frame, all three messages with the same stamp (as the project's SITL)."""
        return [self.attitude(t_ms, kw.get("rpy", (0.0, 0.0, 0.0)), kw.get("rates", (0.0, 0.0, 0.0))),
                self.position(t_ms, kw.get("xyz", (0.0, 0.0, -10.0)), kw.get("vel", (0.0, 0.0, 0.0))),
                self.servo(t_ms, pwm)]


def write_tlog(path: Path, records: Iterable[tuple[float, bytes]]) -> Path:
    """A tlog of (wall time s, packet) records."""
    w = TlogWriter(path)
    for t, pkt in records:
        w.write(pkt, t)
    w.close()
    return path


def flight(ap: FakeAutopilot, t0_ms: int, t1_ms: int, period_ms: int = 4, wall0_s: float = 1.7e9,
           heartbeat_every_ms: int = 1000) -> list[tuple[float, bytes]]:
    """Heartbeats + frames on the autopilot's clock; wall time follows it (real-time recording)."""
    out: list[tuple[float, bytes]] = []
    for t in range(t0_ms, t1_ms, period_ms):
        wall = wall0_s + t / 1000.0
        if t % heartbeat_every_ms == 0:
            out.append((wall, ap.heartbeat()))
        out.extend((wall, b) for b in ap.frame(t))
    return out


def free_udp_socket() -> socket.socket:
    """A UDP socket bound to an ephemeral port on loopback (the fake autopilot's end)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(2.0)
    return s


def parse_all(data: bytes) -> list[Any]:
    mav = mavftc.MAVLink(None)
    mav.robust_parsing = True
    return [m for m in mav.parse_buffer(data) or [] if m.get_type() != "BAD_DATA"]


NAN = math.nan


class FakeClock:
    """A link clock that moves only when a test moves it (``clock.t += dt``)."""

    def __init__(self, t: float = 1000.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


class DatagramConnection:
    """A UDP-like connection handing out given datagrams (the link's UDP fast path, no socket)."""

    datagrams = True

    def __init__(self) -> None:
        self.mav = mavftc.MAVLink(self, 1, 191)
        self.mav.robust_parsing = True
        self.chunks: list[bytes] = []
        #: Source address of each chunk (``recv_from``); missing entries are AUTOPILOT_ADDR.
        self.sources: list[tuple[str, int]] = []
        self.written: list[bytes] = []

    def recv(self, n: int = 0) -> bytes:
        return self.recv_from(n)[0]

    def recv_from(self, n: int = 0) -> tuple[bytes, tuple[str, int] | None]:
        if not self.chunks:
            return b"", None
        return self.chunks.pop(0), (self.sources.pop(0) if self.sources else AUTOPILOT_ADDR)

    def select(self, timeout: float) -> bool:
        return False

    def write(self, buf: bytes) -> None:
        self.written.append(buf)

    def close(self) -> None:
        pass
