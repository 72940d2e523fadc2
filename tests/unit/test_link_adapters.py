"""The command protocol and the SITL adapter, without a network: actions → MAVLink messages."""

from __future__ import annotations

from typing import Any

import pytest

from companion.adapters.base import (
    AutopilotIdentity,
    CommandChannel,
    CommandConfig,
    CommandOutcome,
    ack_result,
    capability_names,
)
from companion.adapters.sitl import SitlAdapter
from companion.mavlink.dialect import mavftc
from companion.samples import AckResult
from companion.supervisor import Compensate, Disarm, Hold, Land, SetStrategy, Strategy

AP = AutopilotIdentity(1, 1, mavftc.MAV_AUTOPILOT_GENERIC, mavftc.MAV_TYPE_QUADROTOR)


class Wire:
    def __init__(self, up: bool = True) -> None:
        self.sent: list[Any] = []
        self.up = up

    def __call__(self, msg: Any) -> bool:
        if self.up:
            self.sent.append(msg)
        return self.up

    def types(self) -> list[str]:
        return [m.get_type() for m in self.sent]


def make(up: bool = True) -> tuple[SitlAdapter, CommandChannel, Wire]:
    wire = Wire(up)
    ch = CommandChannel(wire, CommandConfig(retry_interval_s=0.5, max_attempts=3))
    return SitlAdapter(AP, wire, ch, 4, assume_accepted=not up), ch, wire


def test_retry_increments_confirmation_then_gives_up() -> None:
    wire = Wire()
    ch = CommandChannel(wire, CommandConfig(retry_interval_s=0.5, max_attempts=3))
    done: list[CommandOutcome] = []
    ch.submit(mavftc.MAV_CMD_NAV_LAND, (), 1, 1, 0.0, on_done=done.append)
    for t in (0.2, 0.5, 0.7, 1.0, 1.5):
        ch.service(t)
    assert [m.confirmation for m in wire.sent] == [0, 1, 2]
    assert done == [CommandOutcome.NO_ACK] and ch.gave_up_count == 1


def test_ack_stops_retries_and_in_progress_waits() -> None:
    wire = Wire()
    ch = CommandChannel(wire)
    done: list[CommandOutcome] = []
    ch.submit(mavftc.MAV_CMD_NAV_LAND, (), 1, 1, 0.0, on_done=done.append)
    assert ch.on_ack(mavftc.MAV_CMD_NAV_LAND, mavftc.MAV_RESULT_IN_PROGRESS)
    ch.service(5.0)
    assert len(wire.sent) == 1 and done == []
    ch.on_ack(mavftc.MAV_CMD_NAV_LAND, mavftc.MAV_RESULT_ACCEPTED)
    assert done == [CommandOutcome.ACCEPTED]
    assert not ch.on_ack(mavftc.MAV_CMD_NAV_LAND, mavftc.MAV_RESULT_ACCEPTED)  # nothing pending


def test_same_command_id_is_queued_not_overwritten() -> None:
    wire = Wire()
    ch = CommandChannel(wire)
    iv = mavftc.MAV_CMD_SET_MESSAGE_INTERVAL
    ch.submit(iv, (30, 1e4), 1, 1, 0.0)
    ch.submit(iv, (32, 1e4), 1, 1, 0.0)
    ch.submit(iv, (32, 1e4), 1, 1, 0.0)  # identical to a queued one: ignored
    assert [m.param1 for m in wire.sent] == [30]
    ch.on_ack(iv, mavftc.MAV_RESULT_ACCEPTED)
    ch.service(0.1)
    assert [m.param1 for m in wire.sent] == [30, 32]
    ch.on_ack(iv, mavftc.MAV_RESULT_ACCEPTED)
    assert not ch.in_flight()


def test_in_progress_that_goes_quiet_ends_and_frees_the_queue() -> None:
    wire = Wire()
    ch = CommandChannel(wire, CommandConfig(in_progress_timeout_s=10.0))
    done: list[CommandOutcome] = []
    ch.submit(mavftc.MAV_CMD_NAV_LAND, (), 1, 1, 0.0, on_done=done.append)
    ch.submit(mavftc.MAV_CMD_NAV_LAND, (0, 0, 0, 0, 1.0), 1, 1, 0.0)  # queued behind it
    ch.on_ack(mavftc.MAV_CMD_NAV_LAND, mavftc.MAV_RESULT_IN_PROGRESS)
    ch.service(1.0)
    ch.service(10.5)
    assert done == []  # 9.5 s after the IN_PROGRESS was first seen: still open
    ch.service(11.5)
    assert done == [CommandOutcome.NO_ACK]
    ch.service(11.6)
    assert [m.param5 for m in wire.sent] == [0.0, 1.0]  # the queued one went out


def test_identical_resubmit_still_hears_the_outcome() -> None:
    """A supervisor re-issuing an action (new action id, same command) must get an answer."""
    wire = Wire()
    ch = CommandChannel(wire)
    first: list[CommandOutcome] = []
    again: list[CommandOutcome] = []
    ch.submit(mavftc.MAV_CMD_NAV_LAND, (), 1, 1, 0.0, on_done=first.append)
    ch.submit(mavftc.MAV_CMD_NAV_LAND, (), 1, 1, 0.1, on_done=again.append)
    assert len(wire.sent) == 1
    ch.on_ack(mavftc.MAV_CMD_NAV_LAND, mavftc.MAV_RESULT_ACCEPTED)
    assert first == again == [CommandOutcome.ACCEPTED]


def test_ack_result_mapping() -> None:
    assert ack_result(CommandOutcome.ACCEPTED) is AckResult.ACCEPTED
    assert ack_result(CommandOutcome.NO_ACK) is AckResult.TIMEOUT
    assert ack_result(CommandOutcome.DENIED) is AckResult.REJECTED
    assert ack_result(CommandOutcome.NOT_SENT) is AckResult.REJECTED
    assert ack_result(CommandOutcome.NOT_SENT, assume_accepted=True) is AckResult.ACCEPTED


def test_sitl_capabilities_are_all_seven() -> None:
    ad, _, _ = make()
    assert capability_names(ad.capabilities) == ["DETECTION", "ESTIMATION", "ISOLATION", "PFTC",
                                                 "COMPENSATION", "PARKING", "ROTOR_LOSS_LANDING"]


def test_compensation_streams_per_sample_and_clears_once() -> None:
    ad, _, wire = make()
    ad.stream(10, 0.0)
    assert wire.sent == []  # nothing to say while NONE
    ad.apply(SetStrategy(1, Strategy.AFTC), 20, 0.0)
    ad.apply(Compensate((-1.5, 0.0, 0.01, 0.0), (1.0, 0.7, 1.0, 1.0), Strategy.AFTC), 20, 0.0)
    for t in (30, 40, 50):
        ad.stream(t, 0.0)
    comp = [m for m in wire.sent if m.get_type() == "FTC_COMPENSATION"]
    assert len(comp) == 4 and comp[-1].time_boot_ms == 50
    assert comp[-1].strategy == mavftc.MAVFTC_STRATEGY_AFTC
    assert list(comp[-1].u_offset) == pytest.approx([-1.5, 0.0, 0.01, 0.0])
    assert comp[-1].rotor_count == 4 and comp[-1].rotor_effectiveness[1] == pytest.approx(0.7)
    assert [a.result for a in ad.pop_acks()] == [AckResult.ACCEPTED]
    wire.sent.clear()
    ad.apply(SetStrategy(2, Strategy.NONE), 60, 0.0)
    ad.stream(70, 0.0)
    ad.stream(80, 0.0)
    assert len(wire.sent) == 1 and wire.sent[0].strategy == mavftc.MAVFTC_STRATEGY_NONE
    assert list(wire.sent[0].rotor_effectiveness[:4]) == [1.0] * 4


def test_parking_commands() -> None:
    ad, ch, wire = make()
    ad.apply(Hold(3, (0.0, 0.0, 10.0)), 100, 0.0)
    ad.apply(Land(4, 0.5), 100, 0.0)
    ad.apply(Disarm(5), 100, 0.0)
    cmds = [(m.command, m.param1) for m in wire.sent]
    assert cmds == [(mavftc.MAV_CMD_DO_SET_STANDARD_MODE, mavftc.MAV_STANDARD_MODE_POSITION_HOLD),
                    (mavftc.MAV_CMD_NAV_LAND, 0.0), (mavftc.MAV_CMD_COMPONENT_ARM_DISARM, 0.0)]
    assert all(m.target_system == 1 and m.target_component == 1 for m in wire.sent)
    ch.on_ack(mavftc.MAV_CMD_NAV_LAND, mavftc.MAV_RESULT_ACCEPTED)
    ch.on_ack(mavftc.MAV_CMD_COMPONENT_ARM_DISARM, mavftc.MAV_RESULT_ACCEPTED)
    assert {(a.command_id, a.result) for a in ad.pop_acks()} == {(4, AckResult.ACCEPTED),
                                                                  (5, AckResult.ACCEPTED)}
    assert ad.status.parking_phase == mavftc.MAVFTC_PARKING_DONE


def test_hold_refused_falls_back_to_loiter() -> None:
    ad, ch, wire = make()
    ad.apply(Hold(7, (0.0, 0.0, 10.0)), 100, 0.0)
    ch.on_ack(mavftc.MAV_CMD_DO_SET_STANDARD_MODE, mavftc.MAV_RESULT_UNSUPPORTED)
    assert wire.sent[-1].command == mavftc.MAV_CMD_NAV_LOITER_UNLIM
    assert ad.pop_acks() == []
    ch.on_ack(mavftc.MAV_CMD_NAV_LOITER_UNLIM, mavftc.MAV_RESULT_ACCEPTED)
    assert [(a.command_id, a.result) for a in ad.pop_acks()] == [(7, AckResult.ACCEPTED)]


def test_not_sending_reports_accepted_for_the_log() -> None:
    ad, _, wire = make(up=False)
    ad.apply(Land(9, 0.5), 100, 0.0)
    assert wire.sent == []
    assert [(a.command_id, a.result) for a in ad.pop_acks()] == [(9, AckResult.ACCEPTED)]


def test_hold_fallback_is_the_mode_adapters_one() -> None:
    # One implementation of "first alternative, on a refusal the next" (CommandingAdapter._try):
    # a temporarily rejected hold falls back to LOITER on the SITL as on ArduPilot/PX4, rather than
    # waiting for the supervisor's retry.
    from companion.adapters.base import CommandingAdapter
    from companion.adapters.mode_parking import ModeParkingAdapter

    assert issubclass(SitlAdapter, CommandingAdapter) and issubclass(ModeParkingAdapter, CommandingAdapter)
    assert "_try" not in vars(SitlAdapter) and "_try" not in vars(ModeParkingAdapter)
    ad, ch, wire = make()
    ad.apply(Hold(7, (0.0, 0.0, 10.0)), 100, 0.0)
    ch.on_ack(mavftc.MAV_CMD_DO_SET_STANDARD_MODE, mavftc.MAV_RESULT_TEMPORARILY_REJECTED)
    assert wire.sent[-1].command == mavftc.MAV_CMD_NAV_LOITER_UNLIM
    ch.on_ack(mavftc.MAV_CMD_NAV_LOITER_UNLIM, mavftc.MAV_RESULT_DENIED)  # nothing left: reported
    assert [(a.command_id, a.result) for a in ad.pop_acks()] == [(7, AckResult.REJECTED)]
    assert ad.status.parking_phase == mavftc.MAVFTC_PARKING_FAILED
