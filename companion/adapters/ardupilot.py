"""The ArduPilot (ArduCopter) plugin, recognised by HEARTBEAT.autopilot = MAV_AUTOPILOT_ARDUPILOTMEGA.

Owns: everything ArduPilot-specific: how the supervisor's actions are said to ArduCopter (its
modes, through :class:`~companion.adapters.mode_parking.ModeParkingAdapter`), the streams it must
be asked for, its motor-model parameters (MOT_*, FRAME_*) and their reading into a PWM map, and
what the link must judge itself (:data:`PLUGIN`). Must not touch: sockets, clocks, decisions, the
observers, pymavlink's connection layer, or ``sitl``.

ArduCopter, as flown here (see docs/real_autopilots.md and ../shared/REFERENCE.md):

- Streams are not sent until asked: ATTITUDE and SERVO_OUTPUT_RAW at 100 Hz, LOCAL_POSITION_NED at
  50 Hz with MAV_CMD_SET_MESSAGE_INTERVAL, through :meth:`companion.link.Link.request_stream_rates`;
  the link's one stream check then judges each stream against the rate asked for it and reports
  ok / slow / missing / refused (LOCAL_POSITION_NED only starts once the EKF has an origin, so
  "missing" before that is expected).
- Motor model: MOT_PWM_MIN/MAX, MOT_SPIN_MIN/MAX, MOT_THST_EXPO, FRAME_CLASS/TYPE are asked for with
  PARAM_REQUEST_READ at start; the PARAM_VALUE answers (or a tlog's) are collected by
  :class:`companion.autopilot_params.ParamCollector` and read by :func:`ardupilot_motor_model`:
  the output maps command c ∈ [0, 1] to
  ``PWM = MOT_PWM_MIN + (MOT_SPIN_MIN + c·(MOT_SPIN_MAX − MOT_SPIN_MIN))·(MOT_PWM_MAX − MOT_PWM_MIN)``
  and thrust ∝ ``(1 − MOT_THST_EXPO)·c + MOT_THST_EXPO·c²`` (AP_MotorsMulticopter), exactly the
  profile's :class:`~companion.model.vehicle.PwmMap`. MOT_PWM_MIN/MAX = 0 means "use the throttle
  channel's RC3_MIN/MAX"; those are not read, so the profile's values stand.
- Its land detector flags lift-off early and touchdown late: the link judges ground contact
  itself (:mod:`companion.contact`) and watches for a vehicle lying flipped.
- Modes: MAV_CMD_DO_SET_MODE, param1 = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, param2 = custom mode.
- Fault parking: Hold → BRAKE (stops in place), LOITER if BRAKE is refused; Land → LAND mode
  (ArduCopter descends at LAND_SPEED and disarms by itself once landed); Disarm → nothing to send
  if it has already disarmed, a normal disarm otherwise, and the force-disarm magic (21196) only if
  the normal disarm is refused while the vehicle is on the ground after landing.
- No mixer compensation: ArduPilot has no MAVLink interface for the motor mix, so AFTC and PFTC
  are refused (the supervisor is told REJECTED and the status says why) and an AFTA-level fault
  is handled by parking. Nothing that ArduPilot would not accept from a companion is sent: no
  RC override, no actuator override, no parameter writes.
"""

from __future__ import annotations

from collections.abc import Mapping

from companion.adapters.mode_parking import ModeParkingAdapter, mode_parking_plugin
from companion.autopilot_params import MotorModel, ParamMismatch
from companion.mavlink.dialect import mavftc
from companion.model.vehicle import PwmMap, VehicleProfile

ARDUPILOT_MOTOR_PARAMS = ("MOT_PWM_MIN", "MOT_PWM_MAX", "MOT_SPIN_MIN", "MOT_SPIN_MAX", "MOT_THST_EXPO",
                          "FRAME_CLASS", "FRAME_TYPE")

#: ArduPilot FRAME_CLASS → rotor count (AP_Motors_Class.h), for the frames a profile can describe.
ARDUPILOT_FRAME_CLASS_ROTORS = {1: 4, 2: 6, 3: 8, 4: 8, 5: 6, 7: 3, 10: 8, 12: 12, 14: 10}
ARDUPILOT_FRAME_TYPE_NAMES = {0: "plus", 1: "x", 2: "v", 3: "h", 4: "v-tail", 5: "a-tail", 10: "y6b",
                              12: "dji-x", 13: "clockwise-x", 14: "i", 18: "bf-x"}
#: FRAME_TYPE values whose rotor positions are checked against a quad profile's
FRAME_TYPE_PLUS = 0
FRAME_TYPE_X = 1
#: A rotor closer than this to a body axis is on it (plus frame) [m].
ON_AXIS_TOLERANCE_M = 1e-6

class CopterMode:
    """ArduCopter custom modes (HEARTBEAT.custom_mode, DO_SET_MODE param2)."""

    STABILIZE = 0
    ALT_HOLD = 2
    AUTO = 3
    GUIDED = 4
    LOITER = 5
    RTL = 6
    LAND = 9
    POSHOLD = 16
    BRAKE = 17


COPTER_MODE_NAMES = {v: k for k, v in vars(CopterMode).items() if k.isupper()}

#: Streams ArduCopter must be asked for, and the rates (Hz) asked.
ARDUPILOT_STREAMS_HZ: dict[int, float] = {
    mavftc.MAVLINK_MSG_ID_ATTITUDE: 100.0,
    mavftc.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: 100.0,
    mavftc.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 50.0,
    mavftc.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 2.0,
}


def set_copter_mode(mode: int) -> tuple[int, tuple[float, ...]]:
    """MAV_CMD_DO_SET_MODE with the custom-mode flag and an ArduCopter mode number."""
    return mavftc.MAV_CMD_DO_SET_MODE, (float(mavftc.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(mode))


class ArduPilotAdapter(ModeParkingAdapter):
    """ArduCopter: BRAKE (else LOITER) to hold, LAND mode to land; see the module docstring."""

    name = "ardupilot"
    autopilot_name = "ArduPilot"
    streams_hz = ARDUPILOT_STREAMS_HZ
    param_names = ARDUPILOT_MOTOR_PARAMS

    def _hold_commands(self) -> list[tuple[int, tuple[float, ...]]]:
        return [set_copter_mode(CopterMode.BRAKE), set_copter_mode(CopterMode.LOITER)]

    def _land_commands(self) -> list[tuple[int, tuple[float, ...]]]:
        return [set_copter_mode(CopterMode.LAND)]


def ardupilot_motor_model(params: Mapping[str, float], profile: VehicleProfile) -> MotorModel:
    """ArduPilot MOT_* parameters over the profile's PWM map, field by field; frame checked."""
    base = profile.pwm
    fields = {"min_us": base.min_us, "max_us": base.max_us, "spin_min": base.spin_min,
              "spin_max": base.spin_max, "thrust_expo": base.thrust_expo}
    sources = dict.fromkeys(fields, "profile")
    warnings: list[str] = []
    pwm_min, pwm_max = params.get("MOT_PWM_MIN"), params.get("MOT_PWM_MAX")
    if pwm_min is not None and pwm_max is not None and pwm_min > 0 and pwm_max > pwm_min:
        fields["min_us"], fields["max_us"] = pwm_min, pwm_max
        sources["min_us"] = sources["max_us"] = "param"
    elif pwm_min is not None or pwm_max is not None:
        warnings.append(f"MOT_PWM_MIN/MAX = {pwm_min}/{pwm_max}: range taken from RC3 by ArduPilot, "
                        "not read here; profile values used")
    spin_min, spin_max = params.get("MOT_SPIN_MIN"), params.get("MOT_SPIN_MAX")
    if spin_min is not None and spin_max is not None and 0.0 <= spin_min < spin_max <= 1.0:
        fields["spin_min"], fields["spin_max"] = spin_min, spin_max
        sources["spin_min"] = sources["spin_max"] = "param"
    elif spin_min is not None or spin_max is not None:
        warnings.append(f"MOT_SPIN_MIN/MAX = {spin_min}/{spin_max} incomplete or invalid; "
                        "profile values used")
    expo = params.get("MOT_THST_EXPO")
    if expo is not None:
        if -1.0 < expo <= 1.0:
            fields["thrust_expo"] = expo
            sources["thrust_expo"] = "param"
        else:
            warnings.append(f"MOT_THST_EXPO = {expo} out of (-1, 1]; profile value used")
    frame = _check_ardupilot_frame(params, profile)
    return MotorModel(PwmMap(**fields), sources, frame, tuple(warnings))


def _check_ardupilot_frame(params: Mapping[str, float], profile: VehicleProfile) -> str | None:
    fc, ft = params.get("FRAME_CLASS"), params.get("FRAME_TYPE")
    if fc is None:
        return None
    n = ARDUPILOT_FRAME_CLASS_ROTORS.get(int(fc))
    if n is not None and n != profile.n_rotors:
        raise ParamMismatch(f"FRAME_CLASS {int(fc)} has {n} motors, profile {profile.name} has "
                            f"{profile.n_rotors}")
    kind = ARDUPILOT_FRAME_TYPE_NAMES.get(int(ft), f"type {int(ft)}") if ft is not None else "?"
    if ft is not None and profile.n_rotors == 4 and int(ft) in (FRAME_TYPE_PLUS, FRAME_TYPE_X):
        # plus: every rotor on a body axis; x: none on an axis
        on_axis = [abs(r.x_m) < ON_AXIS_TOLERANCE_M or abs(r.y_m) < ON_AXIS_TOLERANCE_M
                   for r in profile.rotors]
        if (int(ft) == FRAME_TYPE_PLUS) != all(on_axis) or (int(ft) == FRAME_TYPE_X and any(on_axis)):
            raise ParamMismatch(f"FRAME_TYPE {int(ft)} ({kind}) does not match profile {profile.name}'s "
                                "rotor positions")
    return f"class {int(fc)}, {kind}"


PLUGIN = mode_parking_plugin(
    "ardupilot", mavftc.MAV_AUTOPILOT_ARDUPILOTMEGA, ArduPilotAdapter, judge_contact=True,
    motor_params=ARDUPILOT_MOTOR_PARAMS, motor_model=ardupilot_motor_model,
    # ArduPilot casts integer parameters to float (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST)
    params_bytewise=False,
)

__all__ = ["ARDUPILOT_MOTOR_PARAMS", "ARDUPILOT_STREAMS_HZ", "COPTER_MODE_NAMES", "PLUGIN",
           "ArduPilotAdapter",
           "CopterMode", "ardupilot_motor_model", "set_copter_mode"]
