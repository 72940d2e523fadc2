"""Property tests of every SITL handler in-process: valid MAVLink with wrong values changes nothing.

Each message is built with arbitrary values of its fields' wire types (NaN, ±inf, extremes),
packed and decoded again as a link would deliver it, and handed to the real Endpoint's dispatch
around a real Simulator. The rules are docs/sitl_mavlink.md's table: wrong input gets the
standard answer (COMMAND_ACK DENIED or another non-ACCEPTED result, PARAM_VALUE with the old
value, or a counted drop) and leaves the state as it was.
"""

from __future__ import annotations

import math
from types import SimpleNamespace
from typing import Any

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from companion.mavlink.connection import new_parser
from companion.mavlink.dialect import mavftc as C
from sitl.endpoint import SETPOINT_MAX_SPEED_M_S, Endpoint, EndpointConfig
from sitl.links import LinkStats
from sitl.modes import Mode
from sitl.scenario import load_scenario
from sitl.sim import Simulator
from sitl.telemetry import HEARTBEAT_INTERVAL_RANGE_US, MAX_STREAM_INTERVAL_US

floats32 = st.floats(width=32, allow_nan=True, allow_infinity=True)
EXTREMES = [math.nan, math.inf, -math.inf, 3.4e38, -3.4e38, 0.0, -1.0, 1.0]
anyfloat = st.one_of(floats32, st.sampled_from(EXTREMES))
u8 = st.integers(0, 255)
u16 = st.integers(0, 0xFFFF)
u32 = st.integers(0, 0xFFFFFFFF)
MAX_RESULT = max(C.enums["MAV_RESULT"])
SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


class Rig:
    """One endpoint around a hovering, armed vehicle, fed frames from a (255, 190) ground station."""

    def __init__(self) -> None:
        self.sim = Simulator(load_scenario("scenario2_rotor2"))
        self.sent: list[Any] = []
        self.link: Any = SimpleNamespace(
            stats=LinkStats(), seen=set(), send=self.sent.append, fileno=lambda: -1,
            receive=lambda deadline_s, clock: [], param_queue=[], secure=False, signing=None, wanted=None,
            is_udp=True, param_bytewise=False)
        self.ep = Endpoint(self.sim, [self.link], EndpointConfig(speedup=0.0))
        self.link.streams = self.ep._new_streams()
        self.parser = new_parser()

    def deliver(self, msg: Any, src: tuple[int, int] = (255, 190)) -> list[Any]:
        self.sent.clear()
        enc = C.MAVLink(None, srcSystem=src[0], srcComponent=src[1])
        for m in self.parser.parse_buffer(msg.pack(enc)) or []:
            self.ep._on_message(self.link, m, 0.0)
        return list(self.sent)

    def errors(self) -> int:
        return self.ep._errors


_RIG: Rig | None = None


def rig() -> Rig:
    global _RIG
    if _RIG is None:
        _RIG = Rig()
    return _RIG


@SETTINGS
@given(strategy=u8, u=st.lists(anyfloat, min_size=4, max_size=4), n=u8,
       eff=st.lists(anyfloat, min_size=8, max_size=8), compid=st.sampled_from([191, 190, 1, 250]))
def test_ftc_compensation(strategy: int, u: list[float], n: int, eff: list[float], compid: int) -> None:
    r = rig()
    ep = r.ep
    before = (r.sim.compensation, r.sim.controller_name, ep.comp)
    stamp = ep.comp.estimate_ms + 1
    r.deliver(C.MAVLink_ftc_compensation_message(stamp, 1, 1, strategy, u, n, eff), (1, compid))
    lim = ep.offset_limits
    valid = (compid == 191 and strategy <= C.MAVFTC_STRATEGY_PARKING
             and all(math.isfinite(x) and abs(x) <= m for x, m in zip(u, lim, strict=True))
             and (n == 0 or (n == 4 and all(math.isfinite(e) and 0.0 < e <= 1.0 for e in eff[:4]))))
    if valid:
        assert ep.comp.estimate_ms == stamp and ep.comp.strategy == strategy
    else:
        assert (r.sim.compensation, r.sim.controller_name, ep.comp) == before


@SETTINGS
@given(command=st.one_of(st.sampled_from(list(range(0, 600))), u16), params=st.lists(anyfloat, min_size=7,
                                                                                    max_size=7))
def test_command_long(command: int, params: list[float]) -> None:
    r = rig()
    armed, mode = r.sim.armed, r.ep.modes.mode
    out = r.deliver(C.MAVLink_command_long_message(1, 1, command, 0, *params))
    acks = [m for m in out if m.get_type() == "COMMAND_ACK"]
    assert len(acks) == 1 and acks[0].command == command and 0 <= acks[0].result <= MAX_RESULT
    if any(math.isinf(p) for p in params):
        assert acks[0].result != C.MAV_RESULT_ACCEPTED
        assert (r.sim.armed, r.ep.modes.mode) == (armed, mode)
    if r.sim.crashed or not r.sim.armed:  # a fuzzed command may have landed or disarmed it: start over
        global _RIG
        _RIG = None


@SETTINGS
@given(msg_id=st.one_of(st.just(C.MAVLINK_MSG_ID_HEARTBEAT), st.sampled_from([30, 32, 1, 0, 52003]), u32),
       interval=anyfloat)
def test_set_message_interval(msg_id: int, interval: float) -> None:
    r = rig()
    out = r.deliver(C.MAVLink_command_long_message(1, 1, C.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                                   float(msg_id), interval, 0, 0, 0, 0, 0))
    ack = [m for m in out if m.get_type() == "COMMAND_ACK"][0]
    hb = r.link.streams.interval_us[C.MAVLINK_MSG_ID_HEARTBEAT]
    lo, hi = HEARTBEAT_INTERVAL_RANGE_US
    assert lo <= hb <= hi, "the heartbeat is never off nor slower than 1 Hz nor faster than 10 Hz"
    assert all(iv <= MAX_STREAM_INTERVAL_US for iv in r.link.streams.interval_us.values())
    if not math.isfinite(interval) or interval > MAX_STREAM_INTERVAL_US or (interval < 0 and interval != -1):
        assert ack.result != C.MAV_RESULT_ACCEPTED


@SETTINGS
@given(name=st.sampled_from(["LAND_SPEED", "SYS_FAILURE_EN", "SR_ATTITUDE", "FS_COMP_TMO", "NOPE"]),
       value=anyfloat, ptype=u8)
def test_param_set(name: str, value: float, ptype: int) -> None:
    r = rig()
    params = r.ep.params
    old = params.get(name) if name in params else None
    out = r.deliver(C.MAVLink_param_set_message(1, 1, name.encode(), value, ptype))
    if old is None:
        assert not [m for m in out if m.get_type() == "PARAM_VALUE"]
        return
    new = params.get(name)
    spec = params.spec(name)
    fits = ptype == C.MAV_PARAM_TYPE_REAL32 or (
        spec.is_int and C.MAV_PARAM_TYPE_UINT8 <= ptype <= C.MAV_PARAM_TYPE_INT64)
    if not fits or not math.isfinite(value):
        assert new == old
    if new != old:  # accepted: in range
        assert spec.lo <= new <= spec.hi
    else:
        answers = [m for m in out if m.get_type() == "PARAM_VALUE"]
        assert answers, "a refused set is answered with the old value"


@SETTINGS
@given(target=u8, base_mode=u8, custom_mode=u32)
def test_set_mode(target: int, base_mode: int, custom_mode: int) -> None:
    r = rig()
    mode, errors = r.ep.modes.mode, r.errors()
    r.deliver(C.MAVLink_set_mode_message(target, base_mode, custom_mode))
    known = Mode.from_custom_mode(custom_mode) is not None
    if target not in (0, 1):
        assert r.ep.modes.mode == mode  # somebody else's (routed, when they were seen)
    elif not known or target != 1 or not base_mode & C.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        assert r.ep.modes.mode == mode and r.errors() > errors
    assert isinstance(r.ep.modes.mode, Mode)


@SETTINGS
@given(frame=st.sampled_from([C.MAV_FRAME_LOCAL_NED, C.MAV_FRAME_BODY_NED, 200]), mask=u16,
       xyz=st.lists(anyfloat, min_size=3, max_size=3), v=st.lists(anyfloat, min_size=3, max_size=3),
       yaw=anyfloat)
def test_set_position_target(frame: int, mask: int, xyz: list[float], v: list[float], yaw: float) -> None:
    r = rig()
    ep = r.ep
    ep.modes.set_mode(Mode.GUIDED, r.sim.time_s)
    target_before = ep.modes._hold_pos
    errors = r.errors()
    r.deliver(C.MAVLink_set_position_target_local_ned_message(0, 1, 1, frame, mask, *xyz, *v, 0, 0, 0,
                                                              yaw, 0))
    if ep.modes._hold_pos != target_before:
        n, w, up = ep.modes._hold_pos
        assert all(math.isfinite(x) for x in (n, w, up)) and math.hypot(n, w) <= 5000.0
        if not mask & 0b111000:
            assert math.hypot(*v) <= SETPOINT_MAX_SPEED_M_S
    elif frame != C.MAV_FRAME_LOCAL_NED or not all(math.isfinite(x) for x in xyz):
        assert r.errors() > errors


@SETTINGS
@given(tc1=st.integers(-(2**63), 2**63 - 1), ts1=st.integers(-(2**63), 2**63 - 1))
def test_timesync(tc1: int, ts1: int) -> None:
    out = rig().deliver(C.MAVLink_timesync_message(tc1, ts1))
    replies = [m for m in out if m.get_type() == "TIMESYNC"]
    assert len(replies) == (1 if tc1 == 0 else 0)


@SETTINGS
@given(mtype=u8, autopilot=u8, sysid=st.integers(0, 255), compid=u8)
def test_heartbeat_and_sender_ids(mtype: int, autopilot: int, sysid: int, compid: int) -> None:
    r = rig()
    errors = r.errors()
    r.deliver(C.MAVLink_heartbeat_message(mtype, autopilot, 0, 0, 0, 3), (sysid, compid))
    if sysid == 0:
        assert r.errors() == errors + 1  # no sender has system id 0: a counted drop
    assert len(r.ep._companions) <= 16
