"""The autopilot's own motor model, from its parameters: ArduPilot MOT_* / FRAME_*, PX4 THR_MDL_FAC.

Owns: which parameters describe the PWM → thrust map and the frame, a small collector fed with
PARAM_VALUE contents (live over the parameter protocol, or replayed from a tlog), and pure
functions that turn them into a :class:`~companion.model.vehicle.PwmMap` / profile override, falling back
to the profile field by field. Must not touch: pymavlink or sockets (the caller feeds
``(param_id, value)`` pairs), observers, or anything ``SIM_*`` (simulator truth; ignored here on
purpose even when a SITL log carries it).

ArduPilot (AP_MotorsMulticopter): the output maps command c ∈ [0, 1] to
``PWM = MOT_PWM_MIN + (MOT_SPIN_MIN + c·(MOT_SPIN_MAX − MOT_SPIN_MIN))·(MOT_PWM_MAX − MOT_PWM_MIN)``
and thrust ∝ ``(1 − MOT_THST_EXPO)·c + MOT_THST_EXPO·c²`` — exactly the profile's :class:`PwmMap`.
MOT_PWM_MIN/MAX = 0 means "use the throttle channel's RC3_MIN/MAX"; those are not read here, so
the profile's values stand. PX4's THR_MDL_FAC is the same quadratic weight (rel. thrust =
(1 − f)·c + f·c²).
"""

from __future__ import annotations

import dataclasses
import math
import struct
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from companion.model.vehicle import PwmMap, VehicleProfile

ARDUPILOT_MOTOR_PARAMS = ("MOT_PWM_MIN", "MOT_PWM_MAX", "MOT_SPIN_MIN", "MOT_SPIN_MAX", "MOT_THST_EXPO",
                          "FRAME_CLASS", "FRAME_TYPE")
PX4_MOTOR_PARAMS = ("THR_MDL_FAC", "CA_ROTOR_COUNT")
MOTOR_PARAMS = ARDUPILOT_MOTOR_PARAMS + PX4_MOTOR_PARAMS

#: ArduPilot FRAME_CLASS → rotor count (AP_Motors_Class.h), for the frames a profile can describe.
ARDUPILOT_FRAME_CLASS_ROTORS = {1: 4, 2: 6, 3: 8, 4: 8, 5: 6, 7: 3, 10: 8, 12: 12, 14: 10}
ARDUPILOT_FRAME_TYPE_NAMES = {0: "plus", 1: "x", 2: "v", 3: "h", 4: "v-tail", 5: "a-tail", 10: "y6b",
                              12: "dji-x", 13: "clockwise-x", 14: "i", 18: "bf-x"}


#: MAV_PARAM_TYPE values (common.xml): integers 1..8, REAL32 9.
MAV_PARAM_TYPE_REAL32 = 9
_INT_FORMATS = {1: "<B", 2: "<b", 3: "<H", 4: "<h", 5: "<I", 6: "<i"}


def decode_param_value(value: float, param_type: int, bytewise: bool) -> float:
    """A PARAM_VALUE's value as a number: bytewise integers are unpacked from the float's bytes."""
    fmt = _INT_FORMATS.get(int(param_type))
    if not bytewise or fmt is None:
        return float(value)
    raw = struct.pack("<f", value)
    return float(struct.unpack(fmt, raw[: struct.calcsize(fmt)])[0])


class ParamMismatch(ValueError):
    """The vehicle's parameters contradict the profile (e.g. a hexa frame for a quad profile)."""


@dataclass(frozen=True)
class MotorModel:
    """The PWM map to use and where each of its fields came from (``param`` or ``profile``)."""

    pwm: PwmMap
    sources: dict[str, str]
    frame: str | None = None
    warnings: tuple[str, ...] = ()

    def as_event(self) -> dict[str, object]:
        p = self.pwm
        return {"min_us": p.min_us, "max_us": p.max_us, "spin_min": p.spin_min, "spin_max": p.spin_max,
                "thrust_expo": p.thrust_expo, "sources": dict(self.sources), "frame": self.frame,
                "warnings": list(self.warnings)}


class ParamCollector:
    """Keeps the motor-model parameters seen in PARAM_VALUE messages (the newest value wins)."""

    def __init__(self, names: Iterable[str] = MOTOR_PARAMS, *, bytewise: bool = False) -> None:
        self.names_in_order = tuple(names)
        self.names = frozenset(self.names_in_order)
        #: PX4 sends integer parameters bytewise (the int's bytes in the float field,
        #: MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE); ArduPilot casts them (C cast).
        self.bytewise = bytewise
        self.values: dict[str, float] = {}

    def feed(self, param_id: str | bytes, value: float, param_type: int = MAV_PARAM_TYPE_REAL32) -> bool:
        """One PARAM_VALUE (id, value, type); True if it was a parameter of interest."""
        name = param_id.decode(errors="replace") if isinstance(param_id, bytes) else param_id
        name = name.rstrip("\0")
        if name not in self.names:
            return False
        v = decode_param_value(value, param_type, self.bytewise)
        if not math.isfinite(v):
            return False
        self.values[name] = v
        return True

    def missing(self, names: Iterable[str] = ARDUPILOT_MOTOR_PARAMS) -> list[str]:
        return [n for n in names if n not in self.values]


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
    if ft is not None and profile.n_rotors == 4 and int(ft) in (0, 1):
        # plus: every rotor on a body axis; x: none on an axis
        on_axis = [abs(r.x_m) < 1e-6 or abs(r.y_m) < 1e-6 for r in profile.rotors]
        if (int(ft) == 0) != all(on_axis) or (int(ft) == 1 and any(on_axis)):
            raise ParamMismatch(f"FRAME_TYPE {int(ft)} ({kind}) does not match profile {profile.name}'s "
                                "rotor positions")
    return f"class {int(fc)}, {kind}"


def px4_motor_model(params: Mapping[str, float], profile: VehicleProfile) -> MotorModel:
    """PX4: THR_MDL_FAC as the thrust expo; PWM range from the profile (PWM_MAIN_MINn vary per channel)."""
    base = profile.pwm
    sources = {"min_us": "profile", "max_us": "profile", "spin_min": "profile", "spin_max": "profile",
               "thrust_expo": "profile"}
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


def motor_model(autopilot: str, params: Mapping[str, float], profile: VehicleProfile) -> MotorModel:
    """By autopilot name (``ardupilot`` / ``px4``); anything else keeps the profile's map."""
    if autopilot == "ardupilot":
        return ardupilot_motor_model(params, profile)
    if autopilot == "px4":
        return px4_motor_model(params, profile)
    return MotorModel(profile.pwm, dict.fromkeys(("min_us", "max_us", "spin_min", "spin_max", "thrust_expo"),
                                                 "profile"))


def profile_with_motor_model(profile: VehicleProfile, model: MotorModel) -> VehicleProfile:
    """The profile with the PWM map replaced (everything else unchanged)."""
    return dataclasses.replace(profile, pwm=model.pwm)
