"""ArduPilot and PX4 adapters: what each action becomes in MAVLink, fallbacks, refusals, streams."""

from __future__ import annotations

from typing import Any

import pytest

from companion.adapters.ardupilot import ARDUPILOT_STREAMS_HZ, ArduPilotAdapter, CopterMode
from companion.adapters.base import AutopilotIdentity, CommandChannel
from companion.adapters.mode_parking import FORCE_DISARM_MAGIC, OWN_DISARM_WAIT_S
from companion.adapters.px4 import (
    PX4_MOTOR_PARAMS,
    PX4_STREAMS_HZ,
    Px4Adapter,
    StoppedOutputHold,
    px4_custom_mode,
    px4_mode_name,
    px4_mode_parts,
)
from companion.link.ground import FlippedOnGround
from companion.mavlink.dialect import mavftc
from companion.samples import AckResult
from companion.supervisor import Compensate, Disarm, Hold, Land, SetStrategy, Strategy

AP = AutopilotIdentity(1, 1, mavftc.MAV_AUTOPILOT_ARDUPILOTMEGA, mavftc.MAV_TYPE_QUADROTOR)
PX4 = AutopilotIdentity(1, 1, mavftc.MAV_AUTOPILOT_PX4, mavftc.MAV_TYPE_QUADROTOR)


class FakeLink:
    def __init__(self) -> None:
        self.sent: list[Any] = []
        self.commands = CommandChannel(self._send)
        self.armed = True
        self.landed_state = mavftc.MAV_LANDED_STATE_IN_AIR
        self.custom_mode = 0
        self.now_s = 0.0
        self.stream_table: dict[int, float] = {}
        self.params_asked: list[str] = []
        self.messages: list[Any] = []  # what went out beside the command channel

    def _send(self, msg: Any) -> bool:
        self.sent.append(msg)
        return True

    def send(self, msg: Any) -> bool:
        self.messages.append(msg)
        if msg.get_type() == "PARAM_REQUEST_READ":
            self.params_asked.append(msg.param_id)
        return True

    def request_stream_rates(self, rates_hz: dict[int, float], now_s: float) -> None:
        self.stream_table = dict(rates_hz)  # the real link requests and checks them (test_link_frames)

    def last(self) -> tuple[int, tuple[float, ...]]:
        m = self.sent[-1]
        return int(m.command), (m.param1, m.param2, m.param3)

    def ack_last(self, result: int) -> None:
        self.commands.on_ack(int(self.sent[-1].command), result)
        self.commands.service(self.now_s)  # a queued command (same id) goes out on the next service


def make(cls: type, ident: AutopilotIdentity) -> tuple[Any, FakeLink]:
    link = FakeLink()
    adapter = cls(ident, link)
    link.sent.clear()
    return adapter, link


def test_streams_handed_to_the_link_at_their_rates() -> None:
    # The adapter only says which rates it wants; the link asks for them and runs the one stream
    # check (test_link_frames.test_stream_check_judges_each_stream_at_the_rate_asked_for_it).
    for cls, want, param in ((ArduPilotAdapter, ARDUPILOT_STREAMS_HZ, "MOT_THST_EXPO"),
                             (Px4Adapter, PX4_STREAMS_HZ, PX4_MOTOR_PARAMS[0])):
        link = FakeLink()
        ad = cls(AP, link)
        assert link.stream_table == want
        assert not hasattr(ad, "check_streams")
        assert param in link.params_asked
    # ArduPilot: position as fast as attitude, so each sample is complete on its own ATTITUDE
    assert (ARDUPILOT_STREAMS_HZ[mavftc.MAVLINK_MSG_ID_LOCAL_POSITION_NED]
            == ARDUPILOT_STREAMS_HZ[mavftc.MAVLINK_MSG_ID_ATTITUDE])
    assert PX4_STREAMS_HZ[mavftc.MAVLINK_MSG_ID_LOCAL_POSITION_NED] == 50.0


def test_ardupilot_hold_guided_then_brake_then_loiter_and_land_mode() -> None:
    ad, link = make(ArduPilotAdapter, AP)
    ad.apply(Hold(7, (0.0, 0.0, 10.0)), 1000, 0.0)
    assert link.last() == (mavftc.MAV_CMD_DO_SET_MODE, (1.0, float(CopterMode.GUIDED), 0.0))
    link.ack_last(mavftc.MAV_RESULT_DENIED)
    assert link.last() == (mavftc.MAV_CMD_DO_SET_MODE, (1.0, float(CopterMode.BRAKE), 0.0))
    link.ack_last(mavftc.MAV_RESULT_DENIED)
    assert link.last() == (mavftc.MAV_CMD_DO_SET_MODE, (1.0, float(CopterMode.LOITER), 0.0))
    link.ack_last(mavftc.MAV_RESULT_ACCEPTED)
    assert [(a.command_id, a.result) for a in ad.pop_acks()] == [(7, AckResult.ACCEPTED)]
    ad.apply(Land(8, 0.5), 2000, 1.0)
    assert link.last() == (mavftc.MAV_CMD_DO_SET_MODE, (1.0, float(CopterMode.LAND), 0.0))
    assert ad.status.parking_phase == mavftc.MAVFTC_PARKING_LAND


def position_targets(link: FakeLink) -> list[Any]:
    return [m for m in link.messages if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]


def test_ardupilot_guided_hold_flies_back_to_the_hold_point() -> None:
    # BRAKE only stops where the vehicle is; GUIDED is given the hold point as its target
    ad, link = make(ArduPilotAdapter, AP)
    link.messages.clear()
    ad.apply(Hold(7, (1.5, -2.0, 9.5)), 1000, 0.0)  # NWU
    link.ack_last(mavftc.MAV_RESULT_ACCEPTED)
    ad.stream(1010, 0.01)
    assert position_targets(link) == []  # not in GUIDED yet (HEARTBEAT still says LOITER)
    link.custom_mode = CopterMode.GUIDED
    ad.stream(1020, 0.02)
    (m,) = position_targets(link)
    assert (m.target_system, m.target_component, m.coordinate_frame) == (1, 1, mavftc.MAV_FRAME_LOCAL_NED)
    assert (m.x, m.y, m.z) == (1.5, 2.0, -9.5)  # NED
    # position only: every velocity, acceleration and yaw field ignored
    assert m.type_mask & 0b111 == 0 and m.type_mask | 0b111 == 0b110111111111
    ad.stream(1030, 0.03)
    assert len(position_targets(link)) == 1
    ad.stream(1530, 0.53)
    assert len(position_targets(link)) == 2  # repeated: ArduCopter acknowledges no target
    ad.apply(Land(8, 0.5), 2000, 1.0)
    ad.stream(3000, 2.0)
    assert len(position_targets(link)) == 2  # landing: no more targets


def test_ardupilot_disarm_after_land_is_ardupilots_own() -> None:
    # In LAND, ArduCopter refuses a MAVLink disarm until its land detector is sure, then disarms
    # by itself: parking's disarm waits for that instead of being answered FAILED
    ad, link = make(ArduPilotAdapter, AP)
    link.custom_mode = CopterMode.LAND
    ad.apply(Disarm(5), 0, 10.0)
    ad.stream(0, 11.0)
    assert link.sent == [] and ad.pop_acks() == []
    link.armed = False
    ad.stream(0, 11.5)
    assert [(a.command_id, a.result) for a in ad.pop_acks()] == [(5, AckResult.ACCEPTED)]
    assert ad.status.parking_phase == mavftc.MAVFTC_PARKING_DONE
    assert link.sent == []
    # still armed after the wait: a normal disarm after all
    link.armed = True
    ad.apply(Disarm(6), 0, 20.0)
    ad.stream(0, 20.0 + OWN_DISARM_WAIT_S - 0.01)
    assert link.sent == []
    ad.stream(0, 20.0 + OWN_DISARM_WAIT_S)
    assert link.last() == (mavftc.MAV_CMD_COMPONENT_ARM_DISARM, (0.0, 0.0, 0.0))
    link.ack_last(mavftc.MAV_RESULT_ACCEPTED)
    assert [(a.command_id, a.result) for a in ad.pop_acks()] == [(6, AckResult.ACCEPTED)]


def test_no_compensation_claimed_or_sent() -> None:
    for cls, ident in ((ArduPilotAdapter, AP), (Px4Adapter, PX4)):
        ad, link = make(cls, ident)
        assert not ad.capabilities & mavftc.MAVFTC_CAPABILITY_COMPENSATION
        assert not ad.capabilities & mavftc.MAVFTC_CAPABILITY_PFTC
        assert ad.capabilities & mavftc.MAVFTC_CAPABILITY_PARKING
        ad.apply(SetStrategy(3, Strategy.AFTC), 0, 0.0)
        ad.apply(Compensate((1.0, 0.0, 0.0, 0.0), (0.6, 1.0, 1.0, 1.0), Strategy.AFTC), 0, 0.0)
        assert link.sent == []
        assert [(a.command_id, a.result) for a in ad.pop_acks()] == [(3, AckResult.REJECTED)]
        assert any("compensat" in n for n in ad.status.notes)
        ad.apply(SetStrategy(4, Strategy.PARKING), 0, 0.0)
        assert [(a.command_id, a.result) for a in ad.pop_acks()] == [(4, AckResult.ACCEPTED)]


def test_disarm_rules() -> None:
    ad, link = make(ArduPilotAdapter, AP)
    link.armed = False  # ArduCopter's LAND disarmed by itself
    ad.apply(Disarm(1), 0, 0.0)
    assert link.sent == [] and ad.pop_acks()[0].result is AckResult.ACCEPTED
    assert ad.status.parking_phase == mavftc.MAVFTC_PARKING_DONE
    # armed on the ground, normal disarm refused -> force
    link.armed, link.landed_state = True, mavftc.MAV_LANDED_STATE_ON_GROUND
    ad.apply(Disarm(2), 0, 0.0)
    assert link.last() == (mavftc.MAV_CMD_COMPONENT_ARM_DISARM, (0.0, 0.0, 0.0))
    link.ack_last(mavftc.MAV_RESULT_DENIED)
    assert link.last() == (mavftc.MAV_CMD_COMPONENT_ARM_DISARM, (0.0, FORCE_DISARM_MAGIC, 0.0))
    link.ack_last(mavftc.MAV_RESULT_ACCEPTED)
    assert ad.pop_acks()[0].result is AckResult.ACCEPTED
    # in the air: never forced
    link.sent.clear()
    link.landed_state = mavftc.MAV_LANDED_STATE_IN_AIR
    ad.apply(Disarm(3), 0, 0.0)
    link.ack_last(mavftc.MAV_RESULT_DENIED)
    assert len(link.sent) == 1 and ad.pop_acks()[0].result is AckResult.REJECTED


def test_px4_standard_modes_first_then_custom() -> None:
    ad, link = make(Px4Adapter, PX4)
    ad.apply(Hold(1, (0.0, 0.0, 10.0)), 0, 0.0)
    assert link.last() == (mavftc.MAV_CMD_DO_SET_STANDARD_MODE,
                           (float(mavftc.MAV_STANDARD_MODE_POSITION_HOLD), 0.0, 0.0))
    link.ack_last(mavftc.MAV_RESULT_UNSUPPORTED)
    assert link.last() == (mavftc.MAV_CMD_DO_SET_MODE, (1.0, 4.0, 3.0))  # AUTO.LOITER
    link.ack_last(mavftc.MAV_RESULT_ACCEPTED)
    ad.apply(Land(2, 0.7), 0, 0.0)
    land = float(mavftc.MAV_STANDARD_MODE_LAND)
    assert link.last() == (mavftc.MAV_CMD_DO_SET_STANDARD_MODE, (land, 0.0, 0.0))
    link.ack_last(mavftc.MAV_RESULT_DENIED)
    assert link.last() == (mavftc.MAV_CMD_DO_SET_MODE, (1.0, 4.0, 6.0))  # AUTO.LAND
    link.ack_last(mavftc.MAV_RESULT_DENIED)
    assert [a.result for a in ad.pop_acks()] == [AckResult.ACCEPTED, AckResult.REJECTED]
    assert ad.status.parking_phase == mavftc.MAVFTC_PARKING_FAILED


@pytest.mark.parametrize("main,sub,value,name", [
    (4, 3, 0x03040000, "AUTO.LOITER"), (4, 2, 0x02040000, "AUTO.TAKEOFF"),
    (4, 6, 0x06040000, "AUTO.LAND"), (3, 0, 0x00030000, "POSCTL"),
])
def test_px4_custom_mode_encoding(main: int, sub: int, value: int, name: str) -> None:
    assert px4_custom_mode(main, sub) == value
    assert px4_mode_parts(value) == (main, sub)
    assert px4_mode_name(value) == name


def test_stopped_output_hold() -> None:
    h = StoppedOutputHold(4)
    assert h([1490.0, 1490.0, 1490.0, 1490.0], True) == [1490.0] * 4
    assert h([900.0, 1600.0, 1400.0, 1500.0], True) == [1490.0, 1600.0, 1400.0, 1500.0]
    assert h.stopped == (1,)
    assert h([900.0, 1700.0, 1300.0, 1500.0], True)[0] == 1490.0  # held, not the other motors
    assert h([900.0] * 4, True) == [900.0] * 4  # all stopped: not a stopped motor in flight
    assert h([900.0, 1500.0, 1500.0, 1500.0], False)[0] == 900.0  # disarmed: as is
    assert h([900.0, 1500.0, 1500.0, 1500.0], True)[0] == 900.0  # reset by the disarm


def test_flipped_px4_reporting_in_air_is_force_disarmed_only_once_still() -> None:
    """PX4 keeps IN_AIR after a flip: forced only on the FlippedOnGround evidence, never while moving."""
    ev = FlippedOnGround()
    upside_down, still, falling = (2.3, 0.1, 0.0), (0.05, 0.0, 0.02), (0.0, 0.5, -7.6)
    assert not ev.update(0.0, upside_down, falling)
    assert not ev.update(0.5, upside_down, still) and not ev.update(2.4, upside_down, still)
    assert ev.update(2.6, upside_down, still)  # 2.1 s tilted and still
    assert not ev.update(2.7, (0.3, 0.0, 0.0), still)  # level again: cleared
    assert not FlippedOnGround().update(9.0, (0.5, 0.0, 0.0), still)  # 29°: could be flying

    ad, link = make(Px4Adapter, PX4)
    link.armed, link.landed_state = True, mavftc.MAV_LANDED_STATE_IN_AIR
    link.flipped_on_ground = True  # type: ignore[attr-defined]
    ad.apply(Disarm(1), 0, 0.0)
    link.ack_last(mavftc.MAV_RESULT_DENIED)
    assert link.last() == (mavftc.MAV_CMD_COMPONENT_ARM_DISARM, (0.0, FORCE_DISARM_MAGIC, 0.0))
    link.ack_last(mavftc.MAV_RESULT_ACCEPTED)
    link.sent.clear()
    link.flipped_on_ground = False  # type: ignore[attr-defined]
    ad.apply(Disarm(2), 0, 0.0)
    link.ack_last(mavftc.MAV_RESULT_DENIED)
    assert len(link.sent) == 1  # no evidence: never forced
