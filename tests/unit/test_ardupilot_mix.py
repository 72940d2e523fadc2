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
    PRELOAD_CONFIRM_S,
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
from companion.observers import ObserverConfig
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


def test_handover_holds_the_compensated_table_from_the_first_estimate() -> None:
    h = law.TableHandover(PLUS)
    assert h.update((1.0, 1.0, 0.79, 1.0), 0.0, parking=False)[2] == pytest.approx(0.79)
    t = 0.0
    for e in (0.6, 0.55, 0.5) + (0.49,) * 10 + (1.0,):  # converging, then a jump up
        t += 0.01
        assert h.update((1.0, 1.0, e, 1.0), t, parking=False)[2] == pytest.approx(0.79)
    assert not h.yaw_sacrifice
    h.reset()
    assert h.update((1.0, 1.0, 1.0, 1.0), 2.0, parking=False) == (1.0, 1.0, 1.0, 1.0)


def test_handover_follows_confirmed_lower_estimates_only_inside_its_window(monkeypatch: Any) -> None:
    monkeypatch.setattr(law, "HANDOVER_FOLLOW_S", 0.6)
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
        h.update((1.0, 1.0, 0.45, 1.0), 0.6 + 0.01 * (k + 1), parking=False)
    assert h.effectiveness is not None and h.effectiveness[2] == pytest.approx(0.49)


def test_handover_turns_yaw_sacrificing_on_the_confirmed_estimate_and_follows_it() -> None:
    # mul 0.6: the held pre-load (0.54) would never call for it; the estimate does
    h = law.TableHandover(PLUS)
    h.start((1.0, 1.0, 0.54, 1.0), 0.0)
    t = 0.0
    for e in (0.5, 0.45, 0.42):  # above the hover-share margin: compensated, held
        t += 0.01
        assert h.update((1.0, 1.0, e, 1.0), t, parking=True)[2] == pytest.approx(0.54)
    assert not h.yaw_sacrifice
    for _ in range(3):  # an estimate below the margin, not yet confirmed for the window
        t += 0.01
        h.update((1.0, 1.0, 0.36, 1.0), t, parking=True)
    assert not h.yaw_sacrifice
    for _ in range(5):
        t += 0.01
        h.update((1.0, 1.0, 0.36, 1.0), t, parking=True)
    assert h.yaw_sacrifice and h.effectiveness is not None and h.effectiveness[2] == pytest.approx(0.36)
    switched = t
    for _ in range(10):  # follows down from then ...
        t += 0.01
        h.update((1.0, 1.0, 0.2, 1.0), t, parking=True)
    assert h.effectiveness[2] == pytest.approx(0.2)
    h.update((1.0, 1.0, 0.05, 1.0), switched + law.YAW_SACRIFICE_FOLLOW_S + 0.1, parking=True)
    h.update((1.0, 1.0, 0.05, 1.0), switched + law.YAW_SACRIFICE_FOLLOW_S + 0.2, parking=True)
    assert h.effectiveness[2] == pytest.approx(0.2)  # ... for its window, then holds
    # without parking the same estimates never give up yaw
    h = law.TableHandover(PLUS)
    h.start((1.0, 1.0, 0.54, 1.0), 0.0)
    for k in range(10):
        h.update((1.0, 1.0, 0.36, 1.0), 0.01 * (k + 1), parking=False)
    assert not h.yaw_sacrifice


def test_handover_keeps_the_yaw_sacrificing_choice() -> None:
    h = law.TableHandover(PLUS)
    h.update((1.0, 1.0, 0.36, 1.0), 0.0, parking=True)
    assert h.yaw_sacrifice
    h.update((1.0, 1.0, 0.36, 1.0), 0.1, parking=False)
    assert h.yaw_sacrifice
    assert not law.needs_yaw_sacrifice(PLUS, (1.0, 1.0, 0.49, 1.0))  # mul 0.7 stays compensated


# -- the pre-load at isolation ------------------------------------------------------------------
#: Recorded on ArduPilot's SITL (docs/real_autopilots.md, live check): the companion's estimated
#: effectiveness of motor 3 every 10 ms from 7 ms (mul 0.7) / 2 ms (mul 0.6) after the onset
#: until the supervisor's AFTA, nominal table loaded throughout; the rotor was isolated at +178 /
#: +182 ms. The truth at the hover operating point: 0.48 (mul 0.7), 0.34 (mul 0.6): SIM_ENGINE_MUL
#: scales the PWM above 1000 µs, thrust ∝ 0.35c + 0.65c² of the command c.
RECORDED = {
    0.7: (0.007, 0.178, 0.48, (
        0.9974, 0.9949, 0.9908, 0.9855, 0.9793, 0.9719, 0.9628, 0.9521, 0.9401, 0.9273, 0.9133, 0.8986,
        0.8809, 0.8648, 0.8482, 0.8314, 0.8145, 0.7978, 0.7807, 0.7644, 0.7479, 0.7325, 0.7171, 0.7023,
        0.6882, 0.6747, 0.6621)),
    0.6: (0.002, 0.182, 0.34, (
        0.9987, 0.9970, 0.9939, 0.9890, 0.9828, 0.9755, 0.9668, 0.9560, 0.9436, 0.9298, 0.9150, 0.8994,
        0.8828, 0.8649, 0.8468, 0.8283, 0.8101, 0.7914, 0.7723, 0.7517, 0.7338, 0.7164, 0.6989, 0.6826,
        0.6663, 0.6507, 0.6367, 0.6227)),
}
SAMPLE_S = 0.01


def test_butterworth_step_response_and_its_derivative() -> None:
    wb = 10.0
    y0, dy0 = law.butterworth3_step(0.0, wb)
    assert (y0, dy0) == pytest.approx((0.0, 0.0), abs=1e-12)
    assert law.butterworth3_step(3.0, wb)[0] == pytest.approx(1.0, abs=1e-6)
    for t in (0.05, 0.2, 0.4):
        h = 1e-6
        numeric = (law.butterworth3_step(t + h, wb)[0] - law.butterworth3_step(t - h, wb)[0]) / (2 * h)
        assert law.butterworth3_step(t, wb)[1] == pytest.approx(numeric, rel=1e-5)
    # the same response as the estimator's error dynamics s³ + 2ωb s² + 2ωb² s + ωb³
    from scipy import signal
    ts = np.linspace(0.0, 1.0, 101)
    _, y = signal.step(signal.lti([wb ** 3], [1.0, 2 * wb, 2 * wb ** 2, wb ** 3]), T=ts)
    assert np.allclose([law.butterworth3_step(t, wb)[0] for t in ts], y, atol=1e-9)


@pytest.mark.parametrize("loss,t_step_s", [(0.5, 0.0), (0.2, 0.013), (0.65, 0.031)])
def test_prediction_recovers_an_abrupt_loss_the_estimate_has_not_reached(loss: float, t_step_s: float) \
        -> None:
    wb = 10.0
    p = law.StepFaultPrediction(wb)
    for k in range(40):
        t = k * SAMPLE_S
        est = 1.0 - loss * law.butterworth3_step(t - t_step_s, wb)[0]
        p.push((1.0, 1.0, est, 1.0), t)
        if t - t_step_s >= 0.22:  # the estimate 60 % of the loss, then converging
            assert p.effectiveness(2) == pytest.approx(1.0 - loss, abs=0.01)
        # never more than 1/PREDICTION_MIN_FRACTION times the estimated loss (early: bounded)
        assert 1.0 - p.effectiveness(2) <= (1.0 - est) / law.PREDICTION_MIN_FRACTION + 1e-12


@pytest.mark.parametrize("mul", sorted(RECORDED))
def test_prediction_on_recorded_estimates_lies_between_the_truth_and_the_estimate(mul: float) -> None:
    t0_s, isolated_s, truth, seq = RECORDED[mul]
    p = law.StepFaultPrediction(10.0)
    at_isolation = None
    for k, e in enumerate(seq):
        t = t0_s + k * SAMPLE_S
        p.push((1.0, 1.0, e, 1.0), t)
        if t >= isolated_s:
            predicted = p.effectiveness(2)
            assert truth < predicted < e  # below the estimate, above the truth (under-compensates: safe)
            if at_isolation is None:
                at_isolation = (predicted, e)
    assert at_isolation is not None
    predicted, e = at_isolation
    assert predicted - truth < 0.5 * (e - truth)  # the pre-load halves the estimate's error at least


def test_prediction_is_bounded_by_the_estimate_and_its_largest_multiple() -> None:
    p = law.StepFaultPrediction(10.0)
    for k, e in enumerate((0.8, 0.8, 0.8, 0.8)):  # not growing: taken as it is
        p.push((1.0, e, 1.0, 1.0), k * SAMPLE_S)
    assert p.effectiveness(1) == pytest.approx(0.8)
    p = law.StepFaultPrediction(10.0)
    for k, e in enumerate((0.99, 0.9, 0.7, 0.4)):  # a jump far faster than the estimator can make
        p.push((e, 1.0, 1.0, 1.0), k * SAMPLE_S)
    assert p.effectiveness(0) == pytest.approx(1.0 - 0.6 / law.PREDICTION_MIN_FRACTION, abs=1e-9) \
        if 1.0 - 0.6 / law.PREDICTION_MIN_FRACTION > law.MIN_EFFECTIVENESS else law.MIN_EFFECTIVENESS
    assert p.effectiveness(3) == 1.0  # a healthy rotor stays healthy
    with pytest.raises(ValueError):
        law.StepFaultPrediction(0.0)


def test_handover_started_by_a_preload_holds_it() -> None:
    h = law.TableHandover(PLUS)
    assert h.start((1.0, 1.0, 0.57, 1.0), 0.0)[2] == pytest.approx(0.57)
    # the converging estimate is above the pre-load: the table stays
    for k, e in enumerate((0.66, 0.63, 0.60, 0.58)):
        assert h.update((1.0, 1.0, e, 1.0), 0.1 + k * 0.05, parking=False)[2] == pytest.approx(0.57)
    # and lower ones too: the compensated table is held (HANDOVER_FOLLOW_S = 0)
    h.update((1.0, 1.0, 0.50, 1.0), 0.40, parking=False)
    assert h.update((1.0, 1.0, 0.50, 1.0), 0.46, parking=False)[2] == pytest.approx(0.57)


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


def test_announced_script_gets_the_compensated_table_and_aftc_waits_for_its_ack(monkeypatch: Any) -> None:
    monkeypatch.setattr(law, "HANDOVER_FOLLOW_S", 1.0)  # a table that follows, to see the steps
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


def test_only_one_table_in_flight_and_the_latest_wish_follows(monkeypatch: Any) -> None:
    monkeypatch.setattr(law, "HANDOVER_FOLLOW_S", 1.0)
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


# -- the pre-load, through the plugin -----------------------------------------------------------
def recorded_estimates(mul: float) -> list[Any]:
    """The recorded sequence as the observers' estimates (isolation from its recorded moment)."""
    t0_s, isolated_s, _, seq = RECORDED[mul]
    out = []
    for k, e in enumerate(seq):
        t = t0_s + k * SAMPLE_S
        iso = SimpleNamespace(rotor=3) if t >= isolated_s else None
        out.append(SimpleNamespace(t_boot_ms=round(1000 * (100.0 + t)), effectiveness=(1.0, 1.0, e, 1.0),
                                   isolation=iso))
    return out


def feed(ad: ArduPilotAdapter, link: FakeLink, estimates: list[Any], t0_s: float = 100.0) -> None:
    for est in estimates:
        link.now_s = est.t_boot_ms / 1000.0
        ad.on_estimate(est, OBSERVER)


OBSERVER = ObserverConfig()


def test_a_table_is_preloaded_at_isolation_and_aftc_takes_it_over() -> None:
    ad, link = adapter()
    est = recorded_estimates(0.7)
    before = [e for e in est if e.isolation is None]
    feed(ad, link, before)
    assert link.mix_commands() == []  # nothing before isolation
    feed(ad, link, est[len(before):len(before) + 1])
    (cmd,) = link.mix_commands()
    assert cmd.param6 == TABLE_COMPENSATED and (cmd.param1, cmd.param2, cmd.param4) == (1.0, 1.0, 1.0)
    assert 0.48 < cmd.param3 < 0.62  # the prediction, not the estimate 0.78
    link.ack(mavftc.MAV_RESULT_ACCEPTED)
    feed(ad, link, est[len(before) + 1:])
    assert len(link.mix_commands()) == 1  # one pre-load
    # the supervisor's AFTA: acknowledged at once (the table is in force); its higher estimate
    # does not raise the table
    ad.apply(SetStrategy(7, Strategy.AFTC), 0, link.now_s)
    assert [(a.command_id, a.result) for a in ad.pop_acks()] == [(7, AckResult.ACCEPTED)]
    ad.apply(comp((1.0, 1.0, 0.66, 1.0)), 0, link.now_s)
    assert len(link.mix_commands()) == 1
    link.now_s += 1.0  # long after the confirmation window: taken over, kept
    ad.on_estimate(est[-1], OBSERVER)
    assert len(link.mix_commands()) == 1


def test_a_preload_the_supervisor_does_not_take_over_is_undone() -> None:
    ad, link = adapter()
    est = recorded_estimates(0.7)
    feed(ad, link, est)
    link.ack(mavftc.MAV_RESULT_ACCEPTED)
    last = est[-1]
    link.now_s = last.t_boot_ms / 1000.0 + PRELOAD_CONFIRM_S
    ad.on_estimate(last, OBSERVER)
    assert [m.param6 for m in link.mix_commands()] == [TABLE_COMPENSATED, TABLE_NOMINAL]
    # the isolation gone before the supervisor answers: undone at once
    ad, link = adapter()
    feed(ad, link, est)
    link.ack(mavftc.MAV_RESULT_ACCEPTED)
    ad.on_estimate(SimpleNamespace(t_boot_ms=last.t_boot_ms + 10, effectiveness=(1.0,) * 4, isolation=None),
                   OBSERVER)
    assert [m.param6 for m in link.mix_commands()] == [TABLE_COMPENSATED, TABLE_NOMINAL]
    # the pre-load still unanswered when it is undone: the nominal table follows its answer
    ad, link = adapter()
    feed(ad, link, est)
    link.now_s = last.t_boot_ms / 1000.0 + PRELOAD_CONFIRM_S
    ad.on_estimate(last, OBSERVER)
    assert [m.param6 for m in link.mix_commands()] == [TABLE_COMPENSATED]
    link.ack(mavftc.MAV_RESULT_ACCEPTED)
    tables = {m.param5: m.param6 for m in link.mix_commands()}  # (a retry repeats a sequence number)
    assert tables == {1.0: TABLE_COMPENSATED, 2.0: TABLE_NOMINAL}


def test_no_preload_without_the_script_disarmed_or_with_the_papers_observer() -> None:
    est = recorded_estimates(0.7)
    ad, link = adapter(found=None)
    feed(ad, link, est)
    assert link.mix_commands() == []
    ad, link = adapter()
    link.armed = False
    feed(ad, link, est)
    assert link.mix_commands() == []
    ad, link = adapter()
    for e in est:
        ad.on_estimate(e, ObserverConfig(form="paper"))  # not the Butterworth response it inverts
    assert link.mix_commands() == []
