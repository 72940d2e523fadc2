"""The PX4 plugin, recognised by HEARTBEAT.autopilot = MAV_AUTOPILOT_PX4.

Owns: everything PX4-specific: how the supervisor's actions are said to PX4 (standard modes,
then its custom-mode encoding), its stream table, its motor-model parameters (THR_MDL_FAC,
CA_ROTOR_COUNT) and their reading, the reading of its actuator outputs for a stopped motor
(:class:`StoppedOutputHold`), and what the link must judge itself (:data:`PLUGIN`). Must not
touch: sockets, clocks, decisions, the observers, pymavlink's connection layer, or ``sitl``.
The parking machinery is shared with ArduPilot's
(:class:`~companion.adapters.mode_parking.ModeParkingAdapter`).

PX4, as flown here (PX4 SITL with SIH, v1.17 alpha; see docs/real_autopilots.md):

- custom_mode = main << 16 | sub << 24 (AUTO.LOITER 0x03040000, AUTO.TAKEOFF 0x02040000,
  AUTO.LAND 0x06040000, POSCTL 0x00030000).
- Fault parking: Hold → MAV_CMD_DO_SET_STANDARD_MODE(POSITION_HOLD), falling back to
  DO_SET_MODE(custom, AUTO, LOITER); Land → DO_SET_STANDARD_MODE(LAND), falling back to
  DO_SET_MODE(custom, AUTO, LAND). PX4 lands at MPC_LAND_SPEED and disarms after COM_DISARM_LAND;
  Disarm follows the shared rule (nothing if already disarmed, force only on the ground).
  SAFE_RECOVERY (an RTL-like standard mode) is not used: parking stops where the fault happened.
- Streams: PX4 streams ATTITUDE, LOCAL_POSITION_NED and SERVO_OUTPUT_RAW by default (~50 Hz on the
  GCS link); they are still asked for at 100/50/100 Hz and checked (an onboard link may differ).
- No compensation claimed. A sound-looking path exists for a *partial* loss: PX4's control
  allocator rebuilds its effectiveness matrix when CA_ROTORn_CT changes, so scaling one rotor's
  thrust coefficient by its estimated effectiveness would re-allocate around it. It is not used:
  it is a persistent parameter write (saved to storage, survives a reboot, and a lost link would
  leave the vehicle with a wrong airframe), PX4 documents no in-flight contract for it, and the
  only faults PX4's injector makes (motor OFF) are total losses, where a quad cannot hold yaw and
  the realistic response is landing (PX4's own documentation). So PX4 gets the ArduPilot treatment:
  detection, estimation, isolation, parking.
- A stopped motor: PX4 outputs its disarmed value (900 µs) on a motor it has stopped (failure
  injection, or its failure handling) while still allocating as if the rotor worked.
  :class:`StoppedOutputHold` turns that into "the allocation still wants the last running
  command, the rotor gives nothing", which is what the observers need to see the loss; without
  it a stopped motor reads as "commanded to zero" and the motion matches the commands.
- Its land detector lags lift-off and touchdown, and after a flip it keeps reporting IN_AIR:
  the link judges ground contact itself and watches for a vehicle lying flipped.
- Motor model: THR_MDL_FAC is the thrust expo (rel. thrust = (1 − f)·c + f·c²); the PWM range
  stays the profile's (PWM_MAIN_MINn vary per channel); CA_ROTOR_COUNT is checked. PX4 sends
  integer parameters bytewise (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence

from companion.adapters.mode_parking import ModeParkingAdapter, mode_parking_plugin
from companion.autopilot_params import PWM_FIELDS, MotorModel, ParamMismatch
from companion.mavlink.dialect import mavftc
from companion.model.vehicle import VehicleProfile

PX4_MOTOR_PARAMS = ("THR_MDL_FAC", "CA_ROTOR_COUNT")

PX4_MAIN_MANUAL = 1
PX4_MAIN_ALTCTL = 2
PX4_MAIN_POSCTL = 3
PX4_MAIN_AUTO = 4
PX4_MAIN_ACRO = 5
PX4_MAIN_OFFBOARD = 6
PX4_AUTO_READY = 1
PX4_AUTO_TAKEOFF = 2
PX4_AUTO_LOITER = 3
PX4_AUTO_MISSION = 4
PX4_AUTO_RTL = 5
PX4_AUTO_LAND = 6
#: PX4's main modes (px4_custom_mode.h), for messages
PX4_MAIN_NAMES = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD", 7: "STABILIZED"}
#: PX4's AUTO sub-modes, for messages
PX4_AUTO_NAMES = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND", 8: "FOLLOW",
                  9: "PRECLAND"}
#: custom_mode bit positions of the main and sub mode
PX4_MAIN_SHIFT = 16
PX4_SUB_SHIFT = 24

#: PX4's disarmed / stopped motor output (pwm_out defaults, fixed in pwm_out_sim).
PX4_PWM_DISARMED_US = 900.0
#: An output at or below this is a stopped motor: above the disarmed value, below any running one.
PX4_PWM_STOPPED_BELOW_US = 950.0
#: An output at or above this is a running motor (PX4 never commands a running motor below PWM min).
PX4_PWM_RUNNING_FROM_US = 1000.0

PX4_STREAMS_HZ: dict[int, float] = {
    mavftc.MAVLINK_MSG_ID_ATTITUDE: 100.0,
    mavftc.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: 100.0,
    mavftc.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 50.0,
    mavftc.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 2.0,
}


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """HEARTBEAT.custom_mode for a PX4 main/sub mode: main << 16 | sub << 24."""
    return (main & 0xFF) << PX4_MAIN_SHIFT | (sub & 0xFF) << PX4_SUB_SHIFT


def px4_mode_parts(custom_mode: int) -> tuple[int, int]:
    """(main, sub) from HEARTBEAT.custom_mode."""
    return (custom_mode >> PX4_MAIN_SHIFT) & 0xFF, (custom_mode >> PX4_SUB_SHIFT) & 0xFF


def px4_mode_name(custom_mode: int) -> str:
    main, sub = px4_mode_parts(custom_mode)
    name = PX4_MAIN_NAMES.get(main, f"MAIN{main}")
    return f"{name}.{PX4_AUTO_NAMES.get(sub, f'SUB{sub}')}" if main == PX4_MAIN_AUTO else name


def set_px4_mode(main: int, sub: int = 0) -> tuple[int, tuple[float, ...]]:
    """MAV_CMD_DO_SET_MODE as PX4 reads it: param2 = main mode, param3 = sub mode."""
    flag = float(mavftc.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
    return mavftc.MAV_CMD_DO_SET_MODE, (flag, float(main), float(sub))


def set_standard_mode(mode: int) -> tuple[int, tuple[float, ...]]:
    return mavftc.MAV_CMD_DO_SET_STANDARD_MODE, (float(mode),)


class Px4Adapter(ModeParkingAdapter):
    """PX4: standard modes first, custom modes as the fallback; see the module docstring."""

    name = "px4"
    autopilot_name = "PX4"
    streams_hz = PX4_STREAMS_HZ
    param_names = PX4_MOTOR_PARAMS

    def _hold_commands(self) -> list[tuple[int, tuple[float, ...]]]:
        return [set_standard_mode(mavftc.MAV_STANDARD_MODE_POSITION_HOLD),
                set_px4_mode(PX4_MAIN_AUTO, PX4_AUTO_LOITER)]

    def _land_commands(self) -> list[tuple[int, tuple[float, ...]]]:
        return [set_standard_mode(mavftc.MAV_STANDARD_MODE_LAND),
                set_px4_mode(PX4_MAIN_AUTO, PX4_AUTO_LAND)]


class StoppedOutputHold:
    """Replace a motor output PX4 has stopped in flight by the last command it ran at.

    A channel at or below ``stopped_below_us`` while the vehicle is armed and at least one other
    motor is running has been stopped by the autopilot, not commanded to idle (PX4 never commands a
    running motor below PWM min). PX4's allocator still counts on that rotor, so what the observers
    must compare the motion with is the command it had before: held here until the channel runs
    again or the vehicle disarms. ``stopped`` says which motors (1-based) are held, for the events.
    """

    def __init__(self, n_rotors: int, stopped_below_us: float = PX4_PWM_STOPPED_BELOW_US,
                 running_from_us: float = PX4_PWM_RUNNING_FROM_US) -> None:
        self.n = n_rotors
        self.stopped_below_us = stopped_below_us
        self.running_from_us = running_from_us
        self._last_running: list[float | None] = [None] * n_rotors
        self.stopped: tuple[int, ...] = ()

    def reset(self) -> None:
        self._last_running = [None] * self.n
        self.stopped = ()

    def __call__(self, pwm_us: Sequence[float], armed: bool) -> list[float]:
        out = [float(v) for v in pwm_us]
        if not armed:
            self.reset()
            return out
        any_running = any(v >= self.running_from_us for v in out)
        stopped = []
        for i, v in enumerate(out[: self.n]):
            last = self._last_running[i]
            if v <= self.stopped_below_us and any_running and last is not None:
                out[i] = last
                stopped.append(i + 1)
            elif v > self.stopped_below_us:
                self._last_running[i] = v
        self.stopped = tuple(stopped)
        return out


def px4_motor_model(params: Mapping[str, float], profile: VehicleProfile) -> MotorModel:
    """PX4: THR_MDL_FAC as the thrust expo; PWM range from the profile (PWM_MAIN_MINn vary per channel)."""
    base = profile.pwm
    sources = dict.fromkeys(PWM_FIELDS, "profile")
    expo = base.thrust_expo
    fac = params.get("THR_MDL_FAC")
    warnings: list[str] = []
    if fac is not None and 0.0 <= fac <= 1.0:
        expo, sources["thrust_expo"] = fac, "param"
    count = params.get("CA_ROTOR_COUNT")
    if count is not None and int(count) != profile.n_rotors:
        raise ParamMismatch(f"CA_ROTOR_COUNT {int(count)} but profile {profile.name} has "
                            f"{profile.n_rotors} rotors")
    pwm = dataclasses.replace(base, thrust_expo=expo)
    return MotorModel(pwm, sources, None, tuple(warnings))


PLUGIN = mode_parking_plugin(
    "px4", mavftc.MAV_AUTOPILOT_PX4, Px4Adapter, judge_contact=True, actuator_filter=StoppedOutputHold,
    motor_params=PX4_MOTOR_PARAMS, motor_model=px4_motor_model, params_bytewise=True,
)

__all__ = ["PLUGIN", "PX4_MOTOR_PARAMS", "PX4_PWM_DISARMED_US", "PX4_STREAMS_HZ", "Px4Adapter",
           "StoppedOutputHold", "px4_custom_mode", "px4_mode_name", "px4_mode_parts", "px4_motor_model",
           "set_px4_mode", "set_standard_mode"]
