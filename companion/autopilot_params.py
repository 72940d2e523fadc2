"""The autopilot's own motor model from its parameters: the generic part.

Owns: a small collector fed with PARAM_VALUE contents (live over the parameter protocol, or
replayed from a tlog), the decoding of integer parameters, :class:`MotorModel` (a PWM map and
where each field came from) and the profile's own model as the fallback. Which parameters an
autopilot has and how they make a PWM map is its plugin's (``motor_params`` / ``motor_model`` of
:class:`companion.adapters.plugin.AutopilotPlugin`). Must not touch: pymavlink or sockets (the
caller feeds ``(param_id, value)`` pairs), observers, or anything ``SIM_*`` (simulator truth;
ignored here on purpose even when a SITL log carries it).
"""

from __future__ import annotations

import dataclasses
import math
import struct
from collections.abc import Iterable
from dataclasses import dataclass

from companion.model.vehicle import PwmMap, VehicleProfile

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

    def __init__(self, names: Iterable[str], *, bytewise: bool = False) -> None:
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

    def missing(self, names: Iterable[str] | None = None) -> list[str]:
        """The parameters of ``names`` (default: all collected for) not seen yet, in order."""
        return [n for n in (self.names_in_order if names is None else names) if n not in self.values]


#: The PwmMap fields a MotorModel reports the source of.
PWM_FIELDS = ("min_us", "max_us", "spin_min", "spin_max", "thrust_expo")


def profile_motor_model(profile: VehicleProfile) -> MotorModel:
    """The profile's own PWM map, every field from the profile (no parameters read)."""
    return MotorModel(profile.pwm, dict.fromkeys(PWM_FIELDS, "profile"))


def profile_with_motor_model(profile: VehicleProfile, model: MotorModel) -> VehicleProfile:
    """The profile with the PWM map replaced (everything else unchanged)."""
    return dataclasses.replace(profile, pwm=model.pwm)
