"""sitl.modes against a fake simulator: arming rules, takeoff, land-and-disarm, failsafe, crash."""

from __future__ import annotations

import pytest

from companion.mavlink.dialect import mavftc as C
from sitl.modes import Mode, ModeMachine
from sitl.params import autopilot_params
from tests.unit.sitl_fake import FakeSim, target


def machine(sim: FakeSim, mission: object | None = None) -> ModeMachine:
    return ModeMachine(sim, autopilot_params(4, 500.0, {}), mission=mission, target_factory=target)


def test_custom_mode_numbers_are_px4_layout() -> None:
    assert Mode.DISARMED == 0x01040000 and Mode.TAKEOFF == 0x02040000 and Mode.HOLD == 0x03040000
    assert Mode.MISSION == 0x04040000 and Mode.LAND == 0x06040000 and Mode.GUIDED == 0x00060000


def test_arm_rules() -> None:
    sim = FakeSim()
    m = machine(sim)
    sim.on_ground = False
    assert m.arm(0.0).result == C.MAV_RESULT_TEMPORARILY_REJECTED
    assert m.arm(0.0, force=True).ok and sim.armed
    sim2 = FakeSim(crashed=True)
    assert machine(sim2).arm(0.0).result == C.MAV_RESULT_DENIED
    sim3 = FakeSim()
    m3 = machine(sim3)
    assert m3.arm(0.0).ok and m3.mode == Mode.HOLD and m3.landed_state() == C.MAV_LANDED_STATE_ON_GROUND
    assert m3.system_status() == C.MAV_STATE_ACTIVE


def test_prearm_check_health_follows_common_xml() -> None:
    """SYS_STATUS PREARM_CHECK: disarmed, healthy iff arming would be accepted; armed, always
    healthy ("Always healthy when armed", common.xml)."""
    from sitl.commands import Home
    from sitl.telemetry import LinkHealth, TelemetryBuilder

    bit = C.MAV_SYS_STATUS_PREARM_CHECK
    sim = FakeSim()
    m = machine(sim)
    tb = TelemetryBuilder(sim, m, Home(), LinkHealth)
    assert tb.sys_status().onboard_control_sensors_health & bit  # on the ground, can arm
    assert m.arm(0.0).ok
    sim.on_ground = False  # flying: arming would be refused, but it is armed
    assert tb.sys_status().onboard_control_sensors_health & bit
    sim.armed = False
    m2 = machine(sim)  # disarmed in the air: pre-arm fails
    assert not TelemetryBuilder(sim, m2, Home(), LinkHealth).sys_status().onboard_control_sensors_health & bit


def test_takeoff_ramps_then_holds() -> None:
    sim = FakeSim()
    m = machine(sim)
    assert m.takeoff(10.0).result == C.MAV_RESULT_TEMPORARILY_REJECTED  # disarmed
    m.arm(0.0)
    assert m.takeoff(0.1).result == C.MAV_RESULT_DENIED
    assert m.takeoff(10.0).ok and m.mode == Mode.TAKEOFF
    assert m.landed_state() == C.MAV_LANDED_STATE_TAKEOFF
    dt = 0.002
    for _ in range(int(10.0 / 1.5 / dt) + 10):
        m.update(sim.time_s, dt)
        sim.fly_to(sim.targets[-1][0][2])  # a perfect vehicle follows the target
    assert m.mode == Mode.HOLD and sim.targets[-1][0] == (0.0, 0.0, 10.0)
    assert m.landed_state() == C.MAV_LANDED_STATE_IN_AIR
    assert any("Takeoff complete" in t for _, t in m.pop_texts())


def test_land_disarms_after_touchdown_delay() -> None:
    sim = FakeSim()
    m = machine(sim)
    m.arm(0.0, force=True)
    sim.fly_to(5.0)
    assert m.land().ok and m.mode == Mode.LAND
    pos, vel, _ = sim.targets[-1]
    assert pos[2] == 5.0 and vel == (0.0, 0.0, -0.5)  # LAND_SPEED default
    assert m.landed_state() == C.MAV_LANDED_STATE_LANDING
    sim.fly_to(0.0)
    m.update(10.0, 0.002)
    assert sim.armed
    m.update(10.6, 0.002)
    assert not sim.armed and m.mode == Mode.DISARMED
    texts = [t for _, t in m.pop_texts()]
    assert "Touchdown" in texts and any("Landed" in t for t in texts)


def test_disarm_in_air_needs_force() -> None:
    sim = FakeSim()
    m = machine(sim)
    m.arm(0.0)
    sim.fly_to(3.0)
    assert m.disarm().result == C.MAV_RESULT_DENIED and sim.armed
    assert m.disarm(force=True).ok and not sim.armed


@pytest.mark.parametrize("sim_gap_s, lands", [(3.1, True), (2.9, False)])
def test_companion_failsafe_is_sim_time(sim_gap_s: float, lands: bool) -> None:
    sim = FakeSim()
    m = machine(sim)
    m.arm(0.0)
    sim.fly_to(10.0)
    m.set_mode(Mode.HOLD, 0.0)
    m.companion_heartbeat(1.0)
    m.set_compensation_active(True, 1.0)
    m.update(1.0 + sim_gap_s, 0.002)  # FS_COMP_TMO is 3 s
    assert (m.mode == Mode.LAND) is lands
    if lands:
        assert any("Failsafe" in t for _, t in m.pop_texts())
        assert m.system_status() == C.MAV_STATE_CRITICAL


def test_no_failsafe_without_compensation() -> None:
    sim = FakeSim()
    m = machine(sim)
    m.arm(0.0)
    sim.fly_to(10.0)
    m.companion_heartbeat(0.0)
    m.update(100.0, 0.002)
    assert m.mode == Mode.HOLD


def test_crash_disarms_and_reports_emergency() -> None:
    sim = FakeSim()
    m = machine(sim)
    m.arm(0.0)
    sim.crashed = True
    m.update(1.0, 0.002)
    assert not sim.armed and m.mode == Mode.DISARMED and m.system_status() == C.MAV_STATE_EMERGENCY
    assert any("Crash" in t for _, t in m.pop_texts())


def test_mission_needs_a_trajectory_and_flight() -> None:
    sim = FakeSim()
    assert machine(sim).mission_start(0.0).result == C.MAV_RESULT_DENIED
    traj = object()
    m = machine(sim, mission=traj)
    m.arm(0.0)
    assert m.mission_start(0.0).result == C.MAV_RESULT_TEMPORARILY_REJECTED  # on the ground
    sim.fly_to(5.0)
    assert m.mission_start(0.0).ok and sim.trajectory is traj and m.mode == Mode.MISSION
    assert m.set_mode(Mode.HOLD, 1.0).ok and sim.trajectory is None


def test_guided_setpoints_only_in_guided() -> None:
    sim = FakeSim()
    m = machine(sim)
    m.arm(0.0)
    sim.fly_to(5.0)
    assert not m.guided_setpoint((1.0, 2.0, 5.0), (0.0, 0.0, 0.0), None)
    assert m.set_mode(Mode.GUIDED, 0.0).ok
    assert m.guided_setpoint((1.0, 2.0, 5.0), (0.0, 0.0, 0.0), 0.3)
    assert sim.targets[-1] == ((1.0, 2.0, 5.0), (0.0, 0.0, 0.0), 0.3)
