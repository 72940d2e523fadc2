"""The ArduPilot factor-table law (companion.model.ardupilot_mix) and the ArduPilot plugin's use
of mavftc_mix.lua: detection by its announcement, the tables sent, the fallback to parking."""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from companion.adapters.ardupilot import (
    EFFECTIVENESS_STEP,
    MAV_CMD_MIX,
    SCRIPT_DETECT_S,
    TABLE_COMPENSATED,
    TABLE_NOMINAL,
    TABLE_YAW_SACRIFICE,
    ArduPilotAdapter,
)
from companion.adapters.base import AutopilotIdentity
from companion.mavlink.dialect import mavftc
from companion.model import ardupilot_mix as law
from companion.model.vehicle import load_profile
from companion.samples import AckResult
from companion.supervisor import Compensate, SetStrategy, Strategy
from tests.unit.link_fakes import FakeAutopilot, parse_all
from tests.unit.test_autopilot_adapters import FakeLink as ModeFakeLink

AP = AutopilotIdentity(1, 1, mavftc.MAV_AUTOPILOT_ARDUPILOTMEGA, mavftc.MAV_TYPE_QUADROTOR)
PLUS = load_profile("ardupilot_quad")
#: ArduPilot's plus table (AP_MotorsMatrix, Motor_mixer_dynamic_setup.lua): roll, pitch, yaw, throttle
AP_PLUS = [(-0.5, 0.0, 0.5, 1.0), (0.5, 0.0, 0.5, 1.0), (0.0, 0.5, -0.5, 1.0), (0.0, -0.5, -0.5, 1.0)]


# -- the law -----------------------------------------------------------------------------------
def test_nominal_table_is_ardupilots_plus_table() -> None:
    assert np.allclose(law.nominal_table(PLUS).rows(), AP_PLUS, atol=1e-12)


@pytest.mark.parametrize("e", [(1.0, 1.0, 0.49, 1.0), (0.36, 0.8, 1.0, 0.9)])
def test_compensated_table_divides_each_motor_by_its_effectiveness(e: tuple[float, ...]) -> None:
    rows = np.array(law.compensated_table(PLUS, e).rows())
    assert np.allclose(rows, np.array(AP_PLUS) / np.array(e)[:, None], atol=1e-12)


def test_compensated_table_restores_the_healthy_wrench() -> None:
    # thrust of motor i = e_i · (its factors · demand): the weak vehicle then makes the healthy one's
    e = (1.0, 1.0, 0.5, 1.0)
    demand = np.array([0.1, -0.05, 0.02, 0.6])  # roll, pitch, yaw, throttle
    weak = np.array(e) * (np.array(law.compensated_table(PLUS, e).rows()) @ demand)
    healthy = np.array(AP_PLUS) @ demand
    assert np.allclose(weak, healthy)


def test_yaw_sacrificing_table_keeps_thrust_roll_pitch_and_gives_up_yaw() -> None:
    e = np.array((1.0, 1.0, 0.3, 1.0))
    t = law.yaw_sacrificing_table(PLUS, tuple(e))
    assert t.yaw == (0.0,) * 4
    # thrust, roll and pitch made by the weak vehicle with this table = the healthy vehicle's
    m = np.array(PLUS.mixer().matrix)[:3]
    for axis, col in ((0, t.throttle), (1, t.roll), (2, t.pitch)):
        healthy = m @ np.array(getattr(law.nominal_table(PLUS), ("throttle", "roll", "pitch")[axis]))
        weak = m @ (e * np.array(col))
        assert np.allclose(weak, healthy, atol=1e-9)


def test_yaw_sacrifice_only_below_the_hover_share() -> None:
    share = law.hover_share(PLUS)
    assert 0.3 < share < 0.5  # ArduPilot SITL quad: 7.35 N of 18.86 N per motor
    assert not law.needs_yaw_sacrifice(PLUS, (1.0, 1.0, 0.7, 1.0))
    assert law.needs_yaw_sacrifice(PLUS, (1.0, 1.0, share, 1.0))


def test_handover_takes_the_first_estimate_then_only_confirmed_lower_ones() -> None:
    h = law.TableHandover(PLUS)
    assert h.update((1.0, 1.0, 0.79, 1.0), 0.0, parking=False)[2] == pytest.approx(0.79)
    # a dip shorter than the confirmation window is not followed
    assert h.update((1.0, 1.0, 0.05, 1.0), 0.01, parking=False)[2] == pytest.approx(0.79)
    assert h.update((1.0, 1.0, 0.75, 1.0), 0.02, parking=False)[2] == pytest.approx(0.79)
    # held below for the window: the highest estimate of the window is taken
    t = 0.02
    for e in (0.6, 0.55, 0.5) + (0.49,) * 10:
        t += 0.01
        got = h.update((1.0, 1.0, e, 1.0), t, parking=False)[2]
    assert got == pytest.approx(0.49)
    # never back up during the fault
    assert h.update((1.0, 1.0, 1.0, 1.0), t + 0.1, parking=False)[2] == pytest.approx(0.49)
    # held after the follow window, whatever the estimate does
    for k in range(10):
        h.update((1.0, 1.0, 0.2, 1.0), law.HANDOVER_FOLLOW_S + 0.01 * (k + 1), parking=False)
    assert h.effectiveness is not None and h.effectiveness[2] == pytest.approx(0.49)
    assert not h.yaw_sacrifice
    h.reset()
    assert h.update((1.0, 1.0, 1.0, 1.0), 2.0, parking=False) == (1.0, 1.0, 1.0, 1.0)


def test_handover_keeps_the_yaw_sacrificing_choice() -> None:
    h = law.TableHandover(PLUS)
    h.update((1.0, 1.0, 0.36, 1.0), 0.0, parking=True)
    assert h.yaw_sacrifice
    h.update((1.0, 1.0, 0.36, 1.0), 0.1, parking=False)
    assert h.yaw_sacrifice
    assert not law.needs_yaw_sacrifice(PLUS, (1.0, 1.0, 0.49, 1.0))  # mul 0.7 stays compensated


# -- the plugin --------------------------------------------------------------------------------
class FakeLink(ModeFakeLink):
    """The mode adapters' fake link, with what the script's side reads: a profile, replay, can_send."""

    def __init__(self, *, replay: bool = False, can_send: bool = True) -> None:
        self.can_send = can_send
        super().__init__()
        self.now_s = 100.0
        self.profile = PLUS
        self.replay = replay

    def _send(self, msg: Any) -> bool:
        return self.can_send and super()._send(msg)

    def send(self, msg: Any) -> bool:
        return self.can_send and super().send(msg)

    def mix_commands(self) -> list[Any]:
        return [m for m in self.sent if m.command == MAV_CMD_MIX]

    def ack(self, result: int) -> None:
        self.commands.on_ack(MAV_CMD_MIX, result)
        self.commands.service(self.now_s)


def announcement(value: int, system_id: int = 1) -> Any:
    ap = FakeAutopilot(system_id)
    msg = mavftc.MAVLink_named_value_float_message(0, b"MFTC_VER", float(value))
    return parse_all(ap.pack(msg))[0]


def adapter(found: int | None = 1, **kw: Any) -> tuple[ArduPilotAdapter, FakeLink]:
    link = FakeLink(**kw)
    ad = ArduPilotAdapter(AP, link, assume_accepted=not link.can_send)
    if found is not None:
        ad.on_message(announcement(found))
    return ad, link


def comp(e: tuple[float, ...], strategy: Strategy = Strategy.AFTC) -> Compensate:
    return Compensate((0.0, 0.0, 0.0, 0.0), e, strategy)


def test_without_announcement_it_parks_as_before_and_says_why() -> None:
    ad, link = adapter(found=None)
    assert not ad.capabilities & mavftc.MAVFTC_CAPABILITY_COMPENSATION
    ad.apply(SetStrategy(7, Strategy.AFTC), 0, link.now_s)
    assert [a.result for a in ad.pop_acks()] == [AckResult.REJECTED]
    ad.apply(comp((1.0, 1.0, 0.5, 1.0)), 0, link.now_s)
    assert link.mix_commands() == []
    ad.stream(0, link.now_s + SCRIPT_DETECT_S)
    assert any("no mavftc_mix.lua announcement" in n for n in ad.status.notes)


def test_a_replay_adds_no_note_without_the_script() -> None:
    ad, link = adapter(found=None, replay=True, can_send=False)
    before = list(ad.status.notes)
    ad.stream(0, link.now_s + 10 * SCRIPT_DETECT_S)
    assert ad.status.notes == before


@pytest.mark.parametrize("value,system_id", [(-1, 1), (1, 2)])
def test_an_inactive_script_or_another_systems_announcement_is_not_used(value: int, system_id: int) -> None:
    ad, link = adapter(found=None)
    ad.on_message(announcement(value, system_id))
    assert not ad.capabilities & mavftc.MAVFTC_CAPABILITY_COMPENSATION


def test_announced_script_gets_the_compensated_table_and_aftc_waits_for_its_ack() -> None:
    ad, link = adapter()
    assert ad.capabilities & mavftc.MAVFTC_CAPABILITY_COMPENSATION
    ad.apply(SetStrategy(7, Strategy.AFTC), 0, link.now_s)
    ad.apply(comp((1.0, 1.0, 0.49, 1.0)), 0, link.now_s)
    assert ad.pop_acks() == []  # not before the script answered
    (cmd,) = link.mix_commands()
    assert (cmd.param1, cmd.param2, cmd.param3, cmd.param4) == pytest.approx((1.0, 1.0, 0.49, 1.0))
    assert (cmd.param5, cmd.param6, cmd.param7) == (1.0, TABLE_COMPENSATED, 4.0)
    link.ack(mavftc.MAV_RESULT_ACCEPTED)
    assert [(a.command_id, a.result) for a in ad.pop_acks()] == [(7, AckResult.ACCEPTED)]
    # a change below the step is not sent; a larger one is, with the next sequence number
    ad.apply(comp((1.0, 1.0, 0.49 - EFFECTIVENESS_STEP / 2, 1.0)), 0, link.now_s + 0.1)
    assert len(link.mix_commands()) == 1
    ad.apply(comp((1.0, 1.0, 0.4, 1.0)), 0, link.now_s + 0.2)
    assert link.mix_commands()[-1].param5 == 2.0


def test_parking_with_a_motor_below_its_hover_share_sends_the_yaw_sacrificing_table() -> None:
    ad, link = adapter()
    ad.apply(comp((1.0, 1.0, 0.3, 1.0), Strategy.PARKING), 0, link.now_s)
    assert link.mix_commands()[-1].param6 == TABLE_YAW_SACRIFICE


def test_only_one_table_in_flight_and_the_latest_wish_follows() -> None:
    ad, link = adapter()
    ad.apply(comp((1.0, 1.0, 0.8, 1.0)), 0, link.now_s)
    ad.apply(comp((1.0, 1.0, 0.7, 1.0)), 0, link.now_s + 0.1)
    ad.apply(comp((1.0, 1.0, 0.5, 1.0)), 0, link.now_s + 0.2)
    assert len(link.mix_commands()) == 1
    link.ack(mavftc.MAV_RESULT_ACCEPTED)
    assert [m.param3 for m in link.mix_commands()] == pytest.approx([0.8, 0.5])


def test_a_denied_table_falls_back_to_parking_and_asks_for_the_nominal_table() -> None:
    ad, link = adapter()
    ad.apply(SetStrategy(7, Strategy.AFTC), 0, link.now_s)
    ad.apply(comp((1.0, 1.0, 0.5, 1.0)), 0, link.now_s)
    link.ack(mavftc.MAV_RESULT_DENIED)
    assert [a.result for a in ad.pop_acks()] == [AckResult.REJECTED]
    assert not ad.capabilities & mavftc.MAVFTC_CAPABILITY_COMPENSATION
    assert link.mix_commands()[-1].param6 == TABLE_NOMINAL
    assert any("DENIED" in n and "parking" in n for n in ad.status.notes)
    n = len(link.mix_commands())
    ad.apply(comp((1.0, 1.0, 0.4, 1.0)), 0, link.now_s)
    assert len(link.mix_commands()) == n  # nothing more is sent to the script


def test_an_unanswered_table_falls_back_like_a_denied_one() -> None:
    ad, link = adapter()
    ad.apply(SetStrategy(7, Strategy.AFTC), 0, link.now_s)
    ad.apply(comp((1.0, 1.0, 0.5, 1.0)), 0, link.now_s)
    t = link.now_s
    for _ in range(link.commands.config.max_attempts + 1):
        t += link.commands.config.retry_interval_s
        link.commands.service(t)
    assert [a.result for a in ad.pop_acks()] == [AckResult.REJECTED]
    assert not ad.capabilities & mavftc.MAVFTC_CAPABILITY_COMPENSATION


def test_strategy_none_restores_the_nominal_table() -> None:
    ad, link = adapter()
    ad.apply(comp((1.0, 1.0, 0.5, 1.0)), 0, link.now_s)
    link.ack(mavftc.MAV_RESULT_ACCEPTED)
    ad.apply(SetStrategy(8, Strategy.NONE), 0, link.now_s)
    assert link.mix_commands()[-1].param6 == TABLE_NOMINAL


def test_a_profile_that_is_not_a_quad_never_lists_compensation() -> None:
    link = FakeLink()
    link.profile = SimpleNamespace(n_rotors=6)  # type: ignore[assignment]  # only its rotor count is read
    ad = ArduPilotAdapter(AP, link)
    ad.on_message(announcement(1))
    assert not ad.capabilities & mavftc.MAVFTC_CAPABILITY_COMPENSATION


def test_no_tables_while_disarmed_and_a_refused_reset_is_no_fallback() -> None:
    ad, link = adapter()
    link.armed = False
    ad.apply(comp((1.0, 1.0, 0.5, 1.0)), 0, link.now_s)
    assert link.mix_commands() == []
    link.armed = True
    ad.apply(comp((1.0, 1.0, 0.5, 1.0)), 0, link.now_s)
    link.ack(mavftc.MAV_RESULT_ACCEPTED)
    ad.apply(SetStrategy(8, Strategy.NONE), 0, link.now_s)
    assert link.mix_commands()[-1].param6 == TABLE_NOMINAL
    link.ack(mavftc.MAV_RESULT_DENIED)
    assert ad.capabilities & mavftc.MAVFTC_CAPABILITY_COMPENSATION
    assert any("nominal table DENIED" in n for n in ad.status.notes)
