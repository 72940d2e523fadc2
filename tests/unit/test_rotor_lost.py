"""The rotor-lost rating (companion.rotor_lost) and the supervisor's rotor-loss landing: command,
retries, the fallback to parking, and the adapters' answers."""

from __future__ import annotations

import math

from companion.adapters.base import CommandOutcome
from companion.bounds import load_bounds
from companion.link.records import LinkStats
from companion.link.transport import DatagramSplitter
from companion.mavlink.dialect import mavftc
from companion.model.mixer import Mixer
from companion.model.vehicle import load_profile
from companion.observers import Estimate, Isolation
from companion.rotor_lost import RotorLostBounds, RotorLostRater
from companion.samples import AckResult, CommandAck, Sample
from companion.severity import Channel, Severity, SeverityState
from companion.supervisor import (
    CommandFailedEvent,
    FtcCore,
    Hold,
    ParkingPhase,
    RotorLossLand,
    RotorLostEvent,
    SetStrategy,
    Strategy,
    Supervisor,
    SupervisorConfig,
)
from sitl.packer import HOT_PACKERS

PROFILE = load_profile("pelican")
MIXER = Mixer(PROFILE)
H = PROFILE.hover_omega_sq_rad2_s2
W = math.sqrt(H)
CFG = RotorLostBounds()


def _sample(t_ms: int, speeds: tuple[float, ...] | None, cmd: tuple[float, ...] = (H,) * 4,
            armed: bool = True, on_ground: bool = False) -> Sample:
    s = Sample.from_outputs(t_ms, (0.0, 0.0, 10.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), cmd,
                            MIXER, on_ground=on_ground, armed=armed)
    return s._replace(rotor_speed_rad_s=speeds)


def _est(t_ms: int, iso: Isolation | None = None, eff: tuple[float, ...] = (1.0,) * 4) -> Estimate:
    return Estimate(t_ms, (0.0,) * 4, (0.0,) * 4, eff, (0.0,) * 4, (0.0,) * 4, (False,) * 4, (), iso, False,
                    False, MIXER.forward((H,) * 4), (H,) * 4)


def _rate(rater: RotorLostRater, speeds: list[tuple[float, ...] | None], **kw: object) -> list[bool]:
    return [rater.update(_sample(10 * k, sp, **kw), _est(10 * k)) for k, sp in enumerate(speeds)]  # type: ignore[arg-type]


def test_a_stopped_rotor_is_rated_lost_after_the_confirmation_samples() -> None:
    r = RotorLostRater(CFG, 4, H)
    dead = (W, 0.0, W, W)
    out = _rate(r, [(W,) * 4] * 5 + [dead] * CFG.confirm_samples + [dead])
    assert out == [False] * (5 + CFG.confirm_samples - 1) + [True, False]  # once
    assert r.lost_rotor == 2 and r.source == "esc speed"


def test_a_slow_rotor_above_the_ratio_or_an_interrupted_run_is_not_lost() -> None:
    r = RotorLostRater(CFG, 4, H)
    slow = (W * (CFG.speed_ratio_bound + 0.05),) + (W,) * 3
    dead = (0.0, W, W, W)
    assert not any(_rate(r, [slow] * 20))
    # the run of low samples restarts when one is not low
    pattern = ([dead] * (CFG.confirm_samples - 1) + [(W,) * 4]) * 5
    assert not any(_rate(r, pattern)) and r.lost_rotor == 0


def test_a_rotor_commanded_near_idle_is_not_rated_by_its_speed() -> None:
    r = RotorLostRater(CFG, 4, H)
    low_cmd = (0.5 * CFG.min_command_frac_hover) ** 2 * H
    out = _rate(r, [(0.0, W, W, W)] * 10, cmd=(low_cmd, H, H, H))
    assert not any(out)


def test_nothing_is_rated_on_the_ground() -> None:
    r = RotorLostRater(CFG, 4, H)
    assert not any(_rate(r, [(0.0, W, W, W)] * 10, on_ground=True))


def test_without_esc_speeds_the_isolated_effectiveness_rates_it() -> None:
    r = RotorLostRater(CFG, 4, H)
    iso = Isolation(3, 5000.0)
    low = (1.0, 1.0, 0.5 * CFG.effectiveness_bound, 1.0)
    t_need_ms = round(CFG.effectiveness_confirm_s * 1000)
    hits = [r.update(_sample(t, None), _est(t, iso, low)) for t in range(0, t_need_ms + 20, 10)]
    assert hits.index(True) * 10 == t_need_ms
    assert r.lost_rotor == 3 and r.source == "effectiveness"
    r2 = RotorLostRater(CFG, 4, H)
    ok = (1.0, 1.0, 2.0 * CFG.effectiveness_bound, 1.0)
    assert not any(r2.update(_sample(t, None), _est(t, iso, ok)) for t in range(0, 1000, 10))


def _lost(rotor: int = 1) -> SeverityState:
    return SeverityState(Severity.ROTOR_LOST, Channel.ROTOR, rotor, True, (Severity.NA,) * 8)


def _park() -> SeverityState:
    return SeverityState(Severity.PARKING, Channel.THRUST, 0, True, (Severity.PARKING,) * 8)


def test_rotor_lost_commands_the_landing_at_once_and_never_leaves_it() -> None:
    sup = Supervisor(SupervisorConfig(), MIXER)
    d = sup.step(_sample(0, None), _est(0), _lost(2))
    cmds = [a for a in d.actions if isinstance(a, RotorLossLand)]
    assert len(cmds) == 1 and cmds[0].rotor == 2
    assert cmds[0].speed_m_s == SupervisorConfig().rotor_loss_descent_m_s
    assert d.strategy is Strategy.ROTOR_LOSS and d.phase is ParkingPhase.LAND
    assert [e.type for e in d.events] == ["strategy", "parking"]
    sup.on_ack(CommandAck(cmds[0].command_id, AckResult.ACCEPTED))
    # the other severities (the observers see a spinning vehicle) change nothing
    d = sup.step(_sample(10, None), _est(10), _park())
    assert d.strategy is Strategy.ROTOR_LOSS and d.actions == ()
    d = sup.step(_sample(20, None, armed=False), _est(20), _park())
    assert d.phase is ParkingPhase.DONE


def test_parking_gives_way_to_a_rotor_lost() -> None:
    sup = Supervisor(SupervisorConfig(), MIXER)
    sup.step(_sample(0, None), _est(0), _park())
    assert sup.strategy is Strategy.PARKING
    d = sup.step(_sample(10, None), _est(10), _lost(1))
    assert any(isinstance(a, RotorLossLand) for a in d.actions) and d.strategy is Strategy.ROTOR_LOSS
    assert sup.pending_commands == tuple(a for a in d.actions if isinstance(a, RotorLossLand))


def test_a_refused_landing_parks_at_once() -> None:
    sup = Supervisor(SupervisorConfig(), MIXER)
    d = sup.step(_sample(0, None), _est(0), _lost(1))
    cmd = next(a for a in d.actions if isinstance(a, RotorLossLand))
    d = sup.on_ack(CommandAck(cmd.command_id, AckResult.REJECTED))
    assert not any(isinstance(a, RotorLossLand) for a in d.actions)  # no retry of a refusal
    failed = [e for e in d.events if isinstance(e, CommandFailedEvent)]
    assert failed and failed[0].fallback == "parking" and failed[0].attempts == 1
    assert d.strategy is Strategy.PARKING and d.phase is ParkingPhase.HOLD
    assert {type(a) for a in d.actions} == {SetStrategy, Hold}
    # and stays parked: no new rotor-loss command for the same rating
    d = sup.step(_sample(10, None), _est(10), _lost(1))
    assert d.strategy is Strategy.PARKING and not any(isinstance(a, RotorLossLand) for a in d.actions)


def test_an_unanswered_landing_is_retried_then_parks() -> None:
    cfg = SupervisorConfig(max_attempts=2, ack_timeout_s=0.5)
    sup = Supervisor(cfg, MIXER)
    sup.step(_sample(0, None), _est(0), _lost(1))
    d = sup.step(_sample(600, None), _est(600), _lost(1))
    assert any(isinstance(a, RotorLossLand) for a in d.actions) and d.strategy is Strategy.ROTOR_LOSS
    d = sup.step(_sample(1200, None), _est(1200), _lost(1))
    assert any(isinstance(e, CommandFailedEvent) and e.result == "timeout" and e.attempts == 2
               for e in d.events)
    assert d.strategy is Strategy.PARKING


def test_core_rates_rotor_lost_from_esc_speeds_and_names_it() -> None:
    core = FtcCore(PROFILE, load_bounds("pelican", PROFILE))
    events: list[object] = []
    lands: list[RotorLossLand] = []
    for k in range(60):
        speeds = (W,) * 4 if k < 50 else (W, W, 0.0, W)
        res = core.step(_sample(10 * k, speeds))
        events += res.events
        lands += [a for a in res.actions if isinstance(a, RotorLossLand)]
    lost = [e for e in events if isinstance(e, RotorLostEvent)]
    assert len(lost) == 1 and lost[0].rotor == 3 and lost[0].source == "esc speed"
    assert lost[0].t_boot_ms == 10 * (50 + CFG.confirm_samples - 1)
    sev = [e for e in events if getattr(e, "type", "") == "severity"]
    assert sev and sev[-1].level == "ROTOR_LOST" and sev[-1].rotor == 3  # type: ignore[attr-defined]
    assert len(lands) == 1 and lands[0].rotor == 3


def test_the_sitl_plugin_says_it_and_the_mode_autopilots_refuse_it() -> None:
    from companion.adapters import sitl
    from companion.adapters.mode_parking import MODE_ADAPTER_CAPABILITIES
    from companion.mavlink.dialect import mavftc

    assert sitl.CAPABILITIES & mavftc.MAVFTC_CAPABILITY_ROTOR_LOSS_LANDING
    assert not MODE_ADAPTER_CAPABILITIES & mavftc.MAVFTC_CAPABILITY_ROTOR_LOSS_LANDING
    sent: list[tuple[int, tuple[float, ...]]] = []

    class Commands:
        def submit(self, command: int, params: tuple[float, ...], *args: object,
                   on_done: object = None) -> None:
            sent.append((command, params))
            assert callable(on_done)
            on_done(CommandOutcome.ACCEPTED)

    from companion.adapters.base import AutopilotIdentity

    ad = sitl.SitlAdapter(AutopilotIdentity(1, 1, 0, 0), lambda m: True, Commands(), 4)  # type: ignore[arg-type]
    ad.apply(RotorLossLand(7, 2, 0.5), 0, 0.0)
    assert sent == [(mavftc.MAV_CMD_USER_1, (2.0, 0.5))]
    assert [(a.command_id, a.result) for a in ad.pop_acks()] == [(7, AckResult.ACCEPTED)]


def test_esc_status_reaches_the_link_on_the_fast_path_as_pymavlink_decodes_it() -> None:
    # the SITL packs ESC_STATUS with its cached packer; the companion's splitter unpacks it without
    # pymavlink's message object: the same values, and the assembler's speeds from them
    rpm = [5230, 0, -5310, 5195]
    msg = mavftc.MAVLink_esc_status_message(0, 123_456_789, rpm, [0.0] * 4, [0.0] * 4)
    frame = HOT_PACKERS[type(msg)].pack(msg, 7, 1, 1)
    stats = LinkStats()
    out = DatagramSplitter(4, stats).split(mavftc.MAVLink(None), frame, None, 0.0, False)
    assert len(out) == 1 and type(out[0]) is tuple
    mid, sysid, compid, values = out[0]
    decoded = mavftc.MAVLink(None).parse_char(frame)
    assert (mid, sysid, compid) == (mavftc.MAVLINK_MSG_ID_ESC_STATUS, 1, 1)
    assert values[0] == decoded.time_usec and list(values[1:5]) == list(decoded.rpm) == rpm
    assert values[13] == decoded.index == 0
