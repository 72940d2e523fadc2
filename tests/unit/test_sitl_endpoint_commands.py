"""sitl.commands against a fake simulator: results, retransmissions, fault injection, streams."""

from __future__ import annotations

import math

from companion.mavlink.dialect import mavftc as C
from sitl.commands import CommandDispatcher, CommandIn, Home
from sitl.modes import Mode, ModeMachine
from sitl.params import autopilot_params
from sitl.telemetry import StreamScheduler
from tests.unit.sitl_fake import FakeSim, target

NAN = math.nan


def setup() -> tuple[FakeSim, ModeMachine, CommandDispatcher, StreamScheduler]:
    sim = FakeSim()
    params = autopilot_params(4, 500.0, {C.MAVLINK_MSG_ID_ATTITUDE: 100.0})
    params.on_set("SIM_ENGINE_FAIL", lambda n, v: None)
    modes = ModeMachine(sim, params, target_factory=target)
    streams = StreamScheduler({C.MAVLINK_MSG_ID_ATTITUDE: 100.0}, 2000,
                              one_shot_ok=lambda m: m in (C.MAVLINK_MSG_ID_ATTITUDE, 148))
    return sim, modes, CommandDispatcher(sim, modes, params, Home()), streams


def cmd(command: int, *p: float, confirmation: int = 0, frame: int | None = None) -> CommandIn:
    params = tuple(float(x) for x in p) + (0.0,) * (7 - len(p))
    return CommandIn(command, params, (255, 190), confirmation, frame)  # type: ignore[arg-type]


def test_unknown_is_unsupported_and_infinite_is_denied() -> None:
    _, _, d, s = setup()
    assert d.handle(cmd(31999), 0.0, s).result == C.MAV_RESULT_UNSUPPORTED
    r = d.handle(cmd(C.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, math.inf), 0.0, s)
    assert r.result == C.MAV_RESULT_DENIED and r.text is not None


def test_rejections_carry_a_reason() -> None:
    _, _, d, s = setup()
    r = d.handle(cmd(C.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, 0, 0, 10), 0.0, s)
    assert r.result == C.MAV_RESULT_TEMPORARILY_REJECTED and "arm" in r.text[1]  # type: ignore[index]


def test_retransmission_is_acked_not_run_again() -> None:
    sim, modes, d, s = setup()
    assert d.handle(cmd(C.MAV_CMD_COMPONENT_ARM_DISARM, 1), 0.0, s).result == 0
    modes.pop_texts()
    a = d.handle(cmd(C.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, 0, 0, 10, confirmation=0), 1.0, s)
    b = d.handle(cmd(C.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, 0, 0, 10, confirmation=1), 1.5, s)
    assert a.result == b.result == C.MAV_RESULT_ACCEPTED and b.duplicate and not a.duplicate
    assert sum("Takeoff to" in t for _, t in modes.pop_texts()) == 1
    # different parameters, or after the window, or confirmation 0 again: a new command
    c = d.handle(cmd(C.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, 0, 0, 12, confirmation=2), 2.0, s)
    assert not c.duplicate
    e = d.handle(cmd(C.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, 0, 0, 12, confirmation=3), 60.0, s)
    assert not e.duplicate
    assert d.stats.duplicates == 1


def test_do_set_mode_px4_and_whole_custom_mode_and_standard_modes() -> None:
    sim, modes, d, s = setup()
    d.handle(cmd(C.MAV_CMD_COMPONENT_ARM_DISARM, 1), 0.0, s)
    sim.fly_to(5.0)
    flag = C.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert d.handle(cmd(C.MAV_CMD_DO_SET_MODE, flag, 6, 0), 0.0, s).result == 0
    assert modes.mode == Mode.GUIDED
    assert d.handle(cmd(C.MAV_CMD_DO_SET_MODE, flag, float(Mode.HOLD)), 0.0, s).result == 0
    assert modes.mode == Mode.HOLD
    assert d.handle(cmd(C.MAV_CMD_DO_SET_MODE, 0, 4, 3), 0.0, s).result == C.MAV_RESULT_DENIED
    assert d.handle(cmd(C.MAV_CMD_DO_SET_MODE, flag, 9, 9), 0.0, s).result == C.MAV_RESULT_DENIED
    std = C.MAV_CMD_DO_SET_STANDARD_MODE
    assert d.handle(cmd(std, C.MAV_STANDARD_MODE_LAND), 0.0, s).result == 0 and modes.mode == Mode.LAND
    assert d.handle(cmd(std, C.MAV_STANDARD_MODE_ORBIT), 0.0, s).result == C.MAV_RESULT_FAILED


def test_inject_failure_needs_sys_failure_en() -> None:
    sim, modes, d, s = setup()
    inj = C.MAV_CMD_INJECT_FAILURE
    r = d.handle(cmd(inj, 101, 1, 1), 0.0, s)
    assert r.result == C.MAV_RESULT_DENIED and "SYS_FAILURE_EN" in r.text[1]  # type: ignore[index]
    d.params.set("SYS_FAILURE_EN", 1)
    assert d.handle(cmd(inj, 101, 1, 3), 0.0, s).result == 0
    assert [(f.rotor, f.kind) for f in sim.faults] == [(3, "total_loss")]
    assert d.handle(cmd(inj, 101, 2, 0), 0.0, s).result == 0
    assert len(sim.faults) == 5 and sim.faults[-1].kind == "stuck"
    assert d.handle(cmd(inj, 101, 0, 0), 0.0, s).result == 0 and not sim.faults
    assert d.handle(cmd(inj, 101, 1, 5), 0.0, s).result == C.MAV_RESULT_DENIED  # no rotor 5
    assert d.handle(cmd(inj, 101, 3, 1), 0.0, s).result == C.MAV_RESULT_UNSUPPORTED
    assert d.handle(cmd(inj, 4, 1, 0), 0.0, s).result == C.MAV_RESULT_UNSUPPORTED


def test_message_interval_limits() -> None:
    _, _, d, s = setup()
    smi = C.MAV_CMD_SET_MESSAGE_INTERVAL
    assert d.handle(cmd(smi, 30, 20000), 0.0, s).result == 0 and s.interval_us[30] == 20000
    assert d.handle(cmd(smi, 30, 1000), 0.0, s).result == C.MAV_RESULT_DENIED  # > control rate
    assert d.handle(cmd(smi, 30, -1), 0.0, s).result == 0 and s.interval_us[30] == 0
    assert d.handle(cmd(smi, 30, 0), 0.0, s).result == 0 and s.interval_us[30] == 10000
    assert d.handle(cmd(smi, 77, 10000), 0.0, s).result == C.MAV_RESULT_DENIED  # not a stream
    assert d.handle(cmd(C.MAV_CMD_REQUEST_MESSAGE, 148), 0.0, s).result == 0
    assert (148, 0.0) in s.due(0)


def test_scheduler_rates_are_exact_in_sim_time() -> None:
    s = StreamScheduler({30: 30.0, 32: 100.0}, 2000)
    counts = {30: 0, 32: 0}
    for tick in range(0, 10_000_000, 2000):  # 10 s of control ticks
        for m, _ in s.due(tick):
            counts[m] += 1
    assert abs(counts[30] - 300) <= 1 and counts[32] == 1000


def test_reposition_converts_global_to_local() -> None:
    sim, modes, d, s = setup()
    d.handle(cmd(C.MAV_CMD_COMPONENT_ARM_DISARM, 1), 0.0, s)
    sim.fly_to(5.0)
    h = Home()
    lat, lon = h.to_global(10.0, 20.0)  # 10 m north, 20 m east
    r = d.handle(cmd(C.MAV_CMD_DO_REPOSITION, -1, 0, 0, NAN, lat, lon, 8.0), 0.0, s)
    assert r.result == 0 and modes.mode == Mode.GUIDED
    pos = sim.targets[-1][0]
    assert abs(pos[0] - 10.0) < 1e-3 and abs(pos[1] + 20.0) < 1e-3 and pos[2] == 8.0
