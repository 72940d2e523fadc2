"""The SITL autopilot's flight modes: Disarmed, TAKEOFF, HOLD, MISSION, GUIDED, LAND, ROTOR_LOSS.

Owns: the mode state machine, what each mode asks of the simulator (a position target or a
trajectory), arming rules, takeoff completion, land-and-disarm, the crash reaction, and the
companion-loss failsafe (compensation active and the companion's HEARTBEAT missing → LAND).
Must not touch: sockets, MAVLink encoding, the wall clock (every rule here is in sim time), the
physics or the controller's internals; what the failsafe flies with (the endpoint owns the
compensation and applies its failsafe choice when :attr:`ModeMachine.failsafe_active` turns on).

custom_mode numbers use PX4's layout (``main_mode << 16 | sub_mode << 24``) so that MAVSDK and
QGroundControl, which decode a non-ArduPilot autopilot's custom_mode that way, name the modes
right. The HEARTBEAT says MAV_AUTOPILOT_GENERIC: this is not PX4, only its mode numbering.

=========  ===========================  ==========  =====================================
mode       PX4 name                     custom_mode  meaning here
=========  ===========================  ==========  =====================================
DISARMED   AUTO.READY  (4, 1)           17039360    motors off, on the ground
TAKEOFF    AUTO.TAKEOFF (4, 2)          33816576    climb at TKOFF_SPEED to the takeoff altitude
HOLD       AUTO.LOITER (4, 3)           50593792    hold the position where the mode was entered
MISSION    AUTO.MISSION (4, 4)          67371008    follow the scenario's trajectory
LAND       AUTO.LAND   (4, 6)           100925440   descend at LAND_SPEED, disarm on touchdown
GUIDED     OFFBOARD    (6, 0)           393216      hold the last SET_POSITION_TARGET_LOCAL_NED
ROTOR_LOSS (4, 16), no PX4 name         268697600   a rotor is lost: spin, hold, descend, off
=========  ===========================  ==========  =====================================

ROTOR_LOSS is entered only by the companion's rotor-loss command (sitl.commands), never by a
mode request, and left only by disarming (the Simulator flies sitl.rotor_loss's law meanwhile;
every other mode request is refused, the cascade cannot fly a vehicle with a rotor gone).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from companion.mavlink.dialect import mavftc
from sitl.params import ParamTable

Vec3 = tuple[float, float, float]

PX4_MAIN_AUTO = 4
PX4_MAIN_OFFBOARD = 6
#: an AUTO sub-mode PX4 does not use (its highest is VTOL_TAKEOFF 10)
SUB_MODE_ROTOR_LOSS = 16


def px4_custom_mode(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)


class Mode(enum.IntEnum):
    """Flight modes; the value is the HEARTBEAT custom_mode (PX4 layout, see the module doc)."""

    DISARMED = px4_custom_mode(PX4_MAIN_AUTO, 1)
    TAKEOFF = px4_custom_mode(PX4_MAIN_AUTO, 2)
    HOLD = px4_custom_mode(PX4_MAIN_AUTO, 3)
    MISSION = px4_custom_mode(PX4_MAIN_AUTO, 4)
    LAND = px4_custom_mode(PX4_MAIN_AUTO, 6)
    GUIDED = px4_custom_mode(PX4_MAIN_OFFBOARD, 0)
    ROTOR_LOSS = px4_custom_mode(PX4_MAIN_AUTO, SUB_MODE_ROTOR_LOSS)

    @classmethod
    def from_custom_mode(cls, value: int) -> Mode | None:
        try:
            return cls(value)
        except ValueError:
            return None


#: MAV_CMD_DO_SET_STANDARD_MODE (262) param1 → our mode
STANDARD_MODES: dict[int, Mode] = {
    mavftc.MAV_STANDARD_MODE_POSITION_HOLD: Mode.HOLD,
    mavftc.MAV_STANDARD_MODE_TAKEOFF: Mode.TAKEOFF,
    mavftc.MAV_STANDARD_MODE_MISSION: Mode.MISSION,
    mavftc.MAV_STANDARD_MODE_LAND: Mode.LAND,
}

ACCEPTED = mavftc.MAV_RESULT_ACCEPTED
TEMPORARILY_REJECTED = mavftc.MAV_RESULT_TEMPORARILY_REJECTED
DENIED = mavftc.MAV_RESULT_DENIED
FAILED = mavftc.MAV_RESULT_FAILED

SEV_INFO = mavftc.MAV_SEVERITY_INFO
SEV_NOTICE = mavftc.MAV_SEVERITY_NOTICE
SEV_WARNING = mavftc.MAV_SEVERITY_WARNING
SEV_CRITICAL = mavftc.MAV_SEVERITY_CRITICAL
SEV_EMERGENCY = mavftc.MAV_SEVERITY_EMERGENCY

#: A takeoff is complete within this of the target altitude (and the ramp has arrived).
TAKEOFF_DONE_TOL_M = 0.3
#: Speed of the descending target that keeps an armed, landed vehicle pressed down [m/s].
PRESS_DOWN_SPEED_M_S = 1.0
#: a hold target this little above the vehicle on the ground is the ground: press down, do not hop
HOLD_ON_GROUND_TOL_M = 0.05
#: MAV_CMD_COMPONENT_ARM_DISARM param2 that forces arming or disarming (as ArduPilot and PX4 take it)
FORCE_DISARM_MAGIC = 21196
MIN_TAKEOFF_ALT_M = 0.5
MAX_TAKEOFF_ALT_M = 500.0


@dataclass(frozen=True)
class Outcome:
    """The result of a mode request: a MAV_RESULT and, when not accepted, why."""

    result: int
    reason: str | None = None

    @property
    def ok(self) -> bool:
        return self.result == ACCEPTED


OK = Outcome(ACCEPTED)

TargetFactory = Callable[[Vec3, Vec3, float], Any]


def _sim_target(pos: Vec3, vel: Vec3, yaw: float) -> Any:
    from sitl.sim import Target

    return Target(pos_m=pos, vel_m_s=vel, yaw_rad=yaw)


class ModeMachine:
    """Modes around one simulator. Call :meth:`update` once per control period.

    ``sim`` is a ``sitl.sim.Simulator`` (or a test double with the same members);
    ``mission`` the scenario's trajectory for MISSION (``None``: MISSION is refused).
    STATUSTEXTs are queued as (severity, text); the endpoint drains them with :meth:`pop_texts`.
    """

    def __init__(self, sim: Any, params: ParamTable, mission: Any | None = None,
                 target_factory: TargetFactory | None = None) -> None:
        self.sim = sim
        self.params = params
        self.mission = mission
        self._target = target_factory or _sim_target
        self.mode = Mode.DISARMED
        self._texts: list[tuple[int, str]] = []
        self._hold_pos: Vec3 = (0.0, 0.0, 0.0)
        self._yaw_rad = 0.0
        self._ramp_z_m = 0.0
        self._goal_z_m = 0.0
        self._xy: tuple[float, float] = (0.0, 0.0)
        self._ground_since_s: float | None = None
        self._armed_at_s = 0.0
        self._crash_reported = False
        # companion-loss failsafe
        self.compensation_active = False
        self._companion_seen_sim_s: float | None = None
        self._failsafe_fired = False

    # -- queries ---------------------------------------------------------------------------
    @property
    def armed(self) -> bool:
        return bool(self.sim.armed)

    def landed_state(self) -> int:
        if not self.armed:
            return mavftc.MAV_LANDED_STATE_ON_GROUND
        if self.mode == Mode.TAKEOFF:
            return mavftc.MAV_LANDED_STATE_TAKEOFF
        if self.sim.on_ground:
            return mavftc.MAV_LANDED_STATE_ON_GROUND
        if self.mode == Mode.LAND:
            return mavftc.MAV_LANDED_STATE_LANDING
        return mavftc.MAV_LANDED_STATE_IN_AIR

    def system_status(self) -> int:
        if self.sim.crashed:
            return mavftc.MAV_STATE_EMERGENCY
        if self._failsafe_fired and self.armed:
            return mavftc.MAV_STATE_CRITICAL
        if self.armed:
            return mavftc.MAV_STATE_ACTIVE
        return mavftc.MAV_STATE_STANDBY

    def can_arm(self) -> Outcome:
        if self.sim.crashed:
            return Outcome(DENIED, "Arm: vehicle has crashed")
        if not self.sim.on_ground:
            return Outcome(TEMPORARILY_REJECTED, "Arm: not on the ground")
        return OK

    def pop_texts(self) -> list[tuple[int, str]]:
        t, self._texts = self._texts, []
        return t

    def say(self, severity: int, text: str) -> None:
        self._texts.append((severity, text))

    # -- state helpers ---------------------------------------------------------------------
    def _pos(self) -> Vec3:
        p = self.sim.state.pos_m
        return (float(p[0]), float(p[1]), float(p[2]))

    def _yaw(self) -> float:
        return float(self.sim.state.euler_rad[2])

    def _set_mode(self, mode: Mode) -> None:
        if mode != self.mode:
            self.mode = mode
            self.say(SEV_INFO, f"Mode {mode.name}")

    def _enter_hold(self, pos: Vec3 | None = None) -> None:
        if self.mode == Mode.MISSION:
            self.sim.set_trajectory(None)
        self._hold_pos = pos if pos is not None else self._pos()
        self._yaw_rad = self._yaw()
        self._set_mode(Mode.HOLD)
        self._apply_hold()

    def _apply_hold(self) -> None:
        x, y, z = self._hold_pos
        if self.sim.on_ground and z <= self._pos()[2] + HOLD_ON_GROUND_TOL_M:
            # Armed on the ground without a takeoff: a target below the ground presses the vehicle
            # down (the core clamps a descending target at ground_ref_floor_m) instead of hopping.
            self.sim.set_target(self._target((x, y, z), (0.0, 0.0, -PRESS_DOWN_SPEED_M_S), self._yaw_rad))
            return
        self.sim.set_target(self._target((x, y, z), (0.0, 0.0, 0.0), self._yaw_rad))

    # -- requests --------------------------------------------------------------------------
    def arm(self, now_s: float, force: bool = False) -> Outcome:
        if self.armed:
            return OK
        if not force:
            why = self.can_arm()
            if not why.ok:
                return why
        self.sim.arm()
        self._armed_at_s = now_s
        self._failsafe_fired = False
        self._crash_reported = False
        self.say(SEV_INFO, "Arming motors" + (" (forced)" if force else ""))
        self._enter_hold()
        return OK

    def disarm(self, force: bool = False, reason: str = "Disarming motors") -> Outcome:
        if not self.armed:
            self.mode = Mode.DISARMED
            return OK
        if not force and not self.sim.on_ground:
            return Outcome(DENIED, f"Disarm: in the air (use force {FORCE_DISARM_MAGIC})")
        if self.mode == Mode.MISSION:
            self.sim.set_trajectory(None)
        self.sim.disarm()
        self.mode = Mode.DISARMED
        self.say(SEV_INFO, reason)
        return OK

    def _rotor_loss_lock(self, what: str) -> Outcome | None:
        """A refusal while ROTOR_LOSS flies (only disarming ends it)."""
        if self.mode == Mode.ROTOR_LOSS and self.armed:
            return Outcome(TEMPORARILY_REJECTED, f"{what}: rotor-loss landing in progress")
        return None

    def rotor_loss_land(self, lost_rotor: int, descent_speed_m_s: float | None) -> Outcome:
        """The companion's rotor-loss command: fly on the other rotors, descend, motors off."""
        if self.sim.crashed:
            return Outcome(DENIED, "Rotor loss: vehicle has crashed")
        if not self.armed or self.sim.on_ground:
            return Outcome(TEMPORARILY_REJECTED, "Rotor loss: not flying")
        if self.mode == Mode.ROTOR_LOSS:
            return OK
        from sitl.rotor_loss import RotorLossError

        try:
            self.sim.start_rotor_loss(lost_rotor, descent_speed_m_s)
        except RotorLossError as exc:
            return Outcome(FAILED, f"Rotor loss: {exc}")
        if self.mode == Mode.MISSION:
            self.sim.set_trajectory(None)
        self._set_mode(Mode.ROTOR_LOSS)
        self.say(SEV_CRITICAL, f"Rotor {lost_rotor} lost: spinning descent")
        return OK

    def set_mode(self, mode: Mode, now_s: float) -> Outcome:
        if (lock := self._rotor_loss_lock(f"Mode {mode.name}")) is not None:
            return lock
        if mode == Mode.DISARMED:
            return Outcome(DENIED, "Mode: use the arm/disarm command to disarm")
        if mode == Mode.TAKEOFF:
            return self.takeoff(None)
        if mode == Mode.LAND:
            return self.land()
        if mode == Mode.MISSION:
            return self.mission_start(now_s)
        if not self.armed:
            return Outcome(TEMPORARILY_REJECTED, f"Mode {mode.name}: disarmed, arm first")
        if mode == Mode.HOLD:
            self._enter_hold()
            return OK
        if mode == Mode.GUIDED:
            if self.mode != Mode.GUIDED:
                self._enter_hold()
                self._set_mode(Mode.GUIDED)
            return OK
        return Outcome(DENIED, f"Mode {mode.name}: not supported")

    def takeoff(self, alt_m: float | None) -> Outcome:
        """Climb to ``alt_m`` above home (None/NaN: param MIS_TAKEOFF_ALT), then HOLD."""
        if (lock := self._rotor_loss_lock("Takeoff")) is not None:
            return lock
        if self.sim.crashed:
            return Outcome(DENIED, "Takeoff: vehicle has crashed")
        if not self.armed:
            return Outcome(TEMPORARILY_REJECTED, "Takeoff: disarmed, arm first")
        if alt_m is None or math.isnan(alt_m):
            alt_m = self.params.get("MIS_TAKEOFF_ALT")
        if not (math.isfinite(alt_m) and MIN_TAKEOFF_ALT_M <= alt_m <= MAX_TAKEOFF_ALT_M):
            return Outcome(DENIED, f"Takeoff: altitude {alt_m:g} m outside "
                                   f"[{MIN_TAKEOFF_ALT_M:g}, {MAX_TAKEOFF_ALT_M:g}]")
        if self.mode == Mode.MISSION:
            self.sim.set_trajectory(None)
        x, y, z = self._pos()
        self._xy = (x, y)
        self._yaw_rad = self._yaw()
        self._ramp_z_m = z
        self._goal_z_m = alt_m
        self._set_mode(Mode.TAKEOFF)
        self.say(SEV_INFO, f"Takeoff to {alt_m:.1f} m")
        return OK

    def land(self) -> Outcome:
        if not self.armed:
            return OK  # already down and safe: nothing to do, and a GCS retrying LAND should not fail
        if self.mode == Mode.ROTOR_LOSS:
            return OK  # it is landing already
        if self.mode == Mode.MISSION:
            self.sim.set_trajectory(None)
        x, y, z = self._pos()
        self._yaw_rad = self._yaw()
        self._ground_since_s = None
        # A descending target: the core moves it at this velocity and stops it just below the
        # ground (ControlConfig.ground_ref_floor_m), so the landed vehicle is pressed down.
        speed = self.params.get("LAND_SPEED")
        self.sim.set_target(self._target((x, y, z), (0.0, 0.0, -speed), self._yaw_rad))
        self._set_mode(Mode.LAND)
        return OK

    def mission_start(self, now_s: float) -> Outcome:
        if (lock := self._rotor_loss_lock("Mission")) is not None:
            return lock
        if self.mission is None:
            return Outcome(DENIED, "Mission: the scenario has no trajectory")
        if not self.armed:
            return Outcome(TEMPORARILY_REJECTED, "Mission: disarmed, arm first")
        if self.sim.on_ground:
            return Outcome(TEMPORARILY_REJECTED, "Mission: take off first")
        self.sim.set_trajectory(self.mission)
        self._set_mode(Mode.MISSION)
        return OK

    def hold_at(self, pos_m: Vec3 | None = None) -> Outcome:
        """NAV_LOITER_UNLIM / DO_REPOSITION without a mode change: hold here (or there)."""
        if (lock := self._rotor_loss_lock("Hold")) is not None:
            return lock
        if not self.armed:
            return Outcome(TEMPORARILY_REJECTED, "Hold: disarmed, arm first")
        if self.sim.on_ground:
            return Outcome(TEMPORARILY_REJECTED, "Hold: on the ground, take off first")
        self._enter_hold(pos_m)
        return OK

    def goto(self, pos_m: Vec3, yaw_rad: float | None = None) -> Outcome:
        """DO_REPOSITION: fly to ``pos_m`` (model NWU) and hold there, in GUIDED."""
        if (lock := self._rotor_loss_lock("Reposition")) is not None:
            return lock
        if not self.armed:
            return Outcome(TEMPORARILY_REJECTED, "Reposition: disarmed, arm first")
        if self.sim.on_ground:
            return Outcome(TEMPORARILY_REJECTED, "Reposition: on the ground, take off first")
        if self.mode == Mode.MISSION:
            self.sim.set_trajectory(None)
        self._hold_pos = pos_m
        self._yaw_rad = self._yaw() if yaw_rad is None else yaw_rad
        self._set_mode(Mode.GUIDED)
        self._apply_hold()
        return OK

    def guided_setpoint(self, pos_m: Vec3, vel_m_s: Vec3, yaw_rad: float | None) -> bool:
        """SET_POSITION_TARGET_LOCAL_NED (already in NWU); only obeyed in GUIDED, as ArduPilot does."""
        if self.mode != Mode.GUIDED or not self.armed:
            return False
        self._hold_pos = pos_m
        if yaw_rad is not None:
            self._yaw_rad = yaw_rad
        self.sim.set_target(self._target(pos_m, vel_m_s, self._yaw_rad))
        return True

    # -- companion failsafe ----------------------------------------------------------------
    @property
    def failsafe_active(self) -> bool:
        """The companion-loss failsafe has taken over (until the next arm)."""
        return self._failsafe_fired

    def companion_heartbeat(self, sim_s: float) -> None:
        self._companion_seen_sim_s = sim_s

    def set_compensation_active(self, active: bool, sim_s: float) -> None:
        if active and not self.compensation_active and self._companion_seen_sim_s is None:
            # the compensation itself proves the companion was alive just now
            self.companion_heartbeat(sim_s)
        self.compensation_active = active

    def _companion_lost(self, sim_s: float) -> bool:
        # Sim time only: the companion paces its heartbeat on the autopilot's clock
        # (time_boot_ms of the telemetry it receives), so a killed companion is noticed after the
        # same flight time at any --speedup, and a faster or slower host changes nothing.
        if self._companion_seen_sim_s is None:
            return False
        return sim_s - self._companion_seen_sim_s > self.params.get("FS_COMP_TMO")

    # -- per control period ----------------------------------------------------------------
    def update(self, sim_s: float, dt_s: float) -> None:
        if self.sim.crashed:
            if not self._crash_reported:
                self._crash_reported = True
                self.say(SEV_EMERGENCY, "Crash: disarming")
                if self.armed:
                    self.disarm(force=True, reason="Crash: motors off")
            self.mode = Mode.DISARMED
            return
        if not self.armed:
            self.mode = Mode.DISARMED
            return
        if (self.compensation_active and not self._failsafe_fired and not self.sim.on_ground
                and self._companion_lost(sim_s)):
            # also in LAND (the companion's own parking): its compensation must not outlive it
            self._failsafe_fired = True
            self.say(SEV_CRITICAL, "Failsafe: companion heartbeat lost, LAND")
            if self.mode != Mode.LAND:
                self.land()
        if self.mode == Mode.TAKEOFF:
            self._update_takeoff(dt_s)
        elif self.mode == Mode.LAND:
            self._update_land(sim_s)
        self._check_preflight_disarm(sim_s)

    def steady(self) -> bool:
        """Whether :meth:`update` would change nothing, nor say anything, at every control period
        for as long as the simulator's flags (armed, crashed, on the ground), the mode and the
        companion's messages stay as they are: a caller may then leave those periods out.
        False wherever a rule of :meth:`update` acts per period or on a timer of sim time."""
        sim = self.sim
        if sim.crashed:
            return self._crash_reported and not self.armed and self.mode == Mode.DISARMED
        if not self.armed:
            return self.mode == Mode.DISARMED
        if self.compensation_active and not self._failsafe_fired and not sim.on_ground:
            return False  # the companion-loss timer runs
        if self.mode == Mode.TAKEOFF:
            return False
        if self.mode == Mode.LAND:
            return not sim.on_ground and self._ground_since_s is None
        return not (self.mode == Mode.HOLD and sim.on_ground and self.params.get("DISARM_PRFLT") > 0.0)

    def _check_preflight_disarm(self, sim_s: float) -> None:
        delay_s = self.params.get("DISARM_PRFLT")
        if (delay_s > 0.0 and self.mode == Mode.HOLD and self.sim.on_ground
                and sim_s - self._armed_at_s > delay_s):
            self.disarm(reason=f"Disarming: no takeoff within {delay_s:g} s")

    def _update_takeoff(self, dt_s: float) -> None:
        speed = self.params.get("TKOFF_SPEED")
        vz = 0.0
        if self._ramp_z_m < self._goal_z_m:
            self._ramp_z_m = min(self._goal_z_m, self._ramp_z_m + speed * dt_s)
            vz = speed if self._ramp_z_m < self._goal_z_m else 0.0
        elif self._ramp_z_m > self._goal_z_m:
            self._ramp_z_m = max(self._goal_z_m, self._ramp_z_m - speed * dt_s)
            vz = -speed if self._ramp_z_m > self._goal_z_m else 0.0
        x, y = self._xy
        self.sim.set_target(self._target((x, y, self._ramp_z_m), (0.0, 0.0, vz), self._yaw_rad))
        if self._ramp_z_m == self._goal_z_m and abs(self._pos()[2] - self._goal_z_m) < TAKEOFF_DONE_TOL_M:
            self.say(SEV_INFO, "Takeoff complete")
            self._enter_hold((x, y, self._goal_z_m))

    def _update_land(self, sim_s: float) -> None:
        if self.sim.on_ground:
            if self._ground_since_s is None:
                self._ground_since_s = sim_s
                self.say(SEV_INFO, "Touchdown")
            if sim_s - self._ground_since_s >= self.params.get("DISARM_DELAY"):
                self.disarm(reason="Landed: disarming")
        else:
            self._ground_since_s = None
