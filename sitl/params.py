"""The SITL autopilot's parameter table and the MAVLink parameter protocol's semantics.

Owns: the parameter specifications (name, default, range, type, meaning), their current
values, validation (range and finiteness) and the PARAM_VALUE answers for
PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET. Applying a value to the simulator is
delegated to an ``on_set`` hook registered by whoever owns that piece (the endpoint wires
SIM_ENGINE_* to ``sim.engine_mul``, stream rates to the scheduler, gains to the controller).

Must not touch: sockets, clocks, the simulator directly. Messages are returned as
(param_id, value, type, count, index) tuples; the endpoint encodes them.

Encoding: integer parameters are sent as a C cast of the integer to float (``1`` → ``1.0``),
as ArduPilot does, and AUTOPILOT_VERSION advertises MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
so clients (MAVSDK, MAVProxy, QGroundControl) decode them that way. Every value fits a float32
exactly (integers are limited to ±2^24).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass

from companion.mavlink.dialect import mavftc

REAL32 = mavftc.MAV_PARAM_TYPE_REAL32
INT32 = mavftc.MAV_PARAM_TYPE_INT32
INT8 = mavftc.MAV_PARAM_TYPE_INT8

#: MAVLink param_id is 16 characters, not NUL terminated when all 16 are used.
PARAM_ID_LEN = 16
_INT_LIMIT = 2**24


class ParamError(ValueError):
    """A parameter name or value is not acceptable (unknown, out of range, non-finite)."""


@dataclass(frozen=True)
class ParamSpec:
    """One parameter. ``lo``/``hi`` are inclusive; integer types must hold integral values."""

    name: str
    default: float
    lo: float
    hi: float
    param_type: int = REAL32
    doc: str = ""
    units: str = ""

    def __post_init__(self) -> None:
        if not 0 < len(self.name) <= PARAM_ID_LEN:
            raise ParamError(f"parameter name {self.name!r} must be 1..{PARAM_ID_LEN} characters")
        if not self.lo <= self.default <= self.hi:
            raise ParamError(f"{self.name}: default {self.default} outside [{self.lo}, {self.hi}]")

    @property
    def is_int(self) -> bool:
        return self.param_type != REAL32

    def check(self, value: float) -> float:
        """The value as stored, or ParamError saying why it is refused."""
        if not math.isfinite(value):
            raise ParamError(f"{self.name}: {value} is not finite")
        if self.is_int:
            if value != round(value) or abs(value) > _INT_LIMIT:
                raise ParamError(f"{self.name}: {value} is not an integer")
            value = float(round(value))
        if not self.lo <= value <= self.hi:
            raise ParamError(f"{self.name}: {value:g} outside [{self.lo:g}, {self.hi:g}]")
        return value


@dataclass(frozen=True)
class ParamValue:
    """The fields of one PARAM_VALUE message."""

    param_id: str
    value: float
    param_type: int
    count: int
    index: int


OnSet = Callable[[str, float], None]


class ParamTable:
    """Ordered parameters with values; index order is registration order (stable for a run)."""

    def __init__(self) -> None:
        self._specs: dict[str, ParamSpec] = {}
        self._values: dict[str, float] = {}
        self._order: list[str] = []
        self._hooks: dict[str, list[OnSet]] = {}

    # -- definition ------------------------------------------------------------------------
    def add(self, spec: ParamSpec, on_set: OnSet | None = None) -> None:
        if spec.name in self._specs:
            raise ParamError(f"parameter {spec.name} defined twice")
        self._specs[spec.name] = spec
        self._values[spec.name] = spec.default
        self._order.append(spec.name)
        if on_set is not None:
            self._hooks.setdefault(spec.name, []).append(on_set)

    def on_set(self, name: str, hook: OnSet) -> None:
        """Call ``hook(name, value)`` after each accepted change of ``name``."""
        self.spec(name)
        self._hooks.setdefault(name, []).append(hook)

    # -- access ----------------------------------------------------------------------------
    def __contains__(self, name: object) -> bool:
        return name in self._specs

    def __len__(self) -> int:
        return len(self._order)

    def __iter__(self) -> Iterator[ParamSpec]:
        return (self._specs[n] for n in self._order)

    def spec(self, name: str) -> ParamSpec:
        try:
            return self._specs[name]
        except KeyError:
            raise ParamError(f"unknown parameter {name!r}") from None

    def get(self, name: str) -> float:
        self.spec(name)
        return self._values[name]

    def get_int(self, name: str) -> int:
        return int(self.get(name))

    def set(self, name: str, value: float) -> float:
        """Validate and store; run hooks. Raises ParamError and leaves the value unchanged if refused.

        A hook that raises ParamError (the simulator refused it) rolls the value back.
        """
        spec = self.spec(name)
        new = spec.check(float(value))
        old = self._values[name]
        self._values[name] = new
        try:
            for hook in self._hooks.get(name, ()):
                hook(name, new)
        except ParamError:
            self._values[name] = old
            raise
        return new

    # -- protocol --------------------------------------------------------------------------
    def value_msg(self, name: str) -> ParamValue:
        spec = self.spec(name)
        return ParamValue(name, self._values[name], spec.param_type, len(self._order),
                          self._order.index(name))

    def read(self, param_id: str, index: int) -> ParamValue:
        """PARAM_REQUEST_READ: by index when index >= 0, else by name."""
        if index >= 0:
            if index >= len(self._order):
                raise ParamError(f"no parameter at index {index}")
            return self.value_msg(self._order[index])
        return self.value_msg(decode_param_id(param_id))

    def handle_set(self, param_id: str, value: float) -> tuple[ParamValue, str | None]:
        """PARAM_SET: the PARAM_VALUE to send and, if refused, why (for a STATUSTEXT).

        A refused set is answered with the unchanged value, as the protocol says; an unknown
        name raises ParamError (there is no PARAM_VALUE to send for it).
        """
        name = decode_param_id(param_id)
        self.spec(name)
        try:
            self.set(name, value)
        except ParamError as e:
            return self.value_msg(name), str(e)
        return self.value_msg(name), None


def decode_param_id(param_id: str | bytes) -> str:
    """param_id as it arrives (bytes or str, NUL padded, maybe 16 chars unterminated) → name."""
    if isinstance(param_id, bytes):
        param_id = param_id.decode("ascii", errors="replace")
    return param_id.split("\x00", 1)[0]


# -- the autopilot's standard parameters --------------------------------------------------------
#: Stream-rate parameters → message id: the default rate of every link. SET_MESSAGE_INTERVAL
#: changes only the link it came on (rates are kept per link, as ArduPilot and PX4 do).
STREAM_PARAMS: dict[str, int] = {
    "SR_ATTITUDE": mavftc.MAVLINK_MSG_ID_ATTITUDE,
    "SR_LOCAL_POS": mavftc.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    "SR_SERVO_OUT": mavftc.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW,
    "SR_ACTUATOR": mavftc.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS,
    "SR_ESC": mavftc.MAVLINK_MSG_ID_ESC_STATUS,
    "SR_GLOBAL_POS": mavftc.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    "SR_SYS_STATUS": mavftc.MAVLINK_MSG_ID_SYS_STATUS,
    "SR_EXT_STATE": mavftc.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    "SR_HOME": mavftc.MAVLINK_MSG_ID_HOME_POSITION,
    "SR_TRUTH": mavftc.MAVLINK_MSG_ID_FTC_SIM_TRUTH,
}


def autopilot_params(n_rotors: int, control_rate_hz: float, stream_rates_hz: dict[int, float]) -> ParamTable:
    """The parameters every SITL autopilot has; the endpoint adds gains and noise from the sim.

    ``stream_rates_hz`` gives each streamed message's default rate (message id → Hz).
    """
    t = ParamTable()
    t.add(ParamSpec("LAND_SPEED", 0.5, 0.1, 3.0, doc="LAND descent speed", units="m/s"))
    t.add(ParamSpec("MIS_TAKEOFF_ALT", 10.0, 0.5, 500.0,
                    doc="takeoff altitude above home when NAV_TAKEOFF gives none (PX4's name)", units="m"))
    t.add(ParamSpec("TKOFF_SPEED", 1.5, 0.2, 5.0, doc="TAKEOFF climb speed", units="m/s"))
    t.add(ParamSpec("DISARM_DELAY", 0.5, 0.0, 10.0,
                    doc="LAND disarms after this long on the ground", units="s"))
    t.add(ParamSpec("DISARM_PRFLT", 10.0, 0.0, 600.0,
                    doc="armed on the ground without a takeoff this long disarms (0 = never)", units="s"))
    t.add(ParamSpec("FS_COMP_TMO", 3.0, 0.5, 60.0,
                    doc="compensation active and no companion HEARTBEAT this long -> LAND", units="s"))
    t.add(ParamSpec("SYS_FAILURE_EN", 0, 0, 1, INT32,
                    doc="1 = accept MAV_CMD_INJECT_FAILURE (as PX4)"))
    t.add(ParamSpec("SIM_ENGINE_FAIL", 0, 0, 2**n_rotors - 1, INT32,
                    doc="bitmask of motors (bit 0 = motor 1) that SIM_ENGINE_MUL scales (ArduPilot SITL)"))
    t.add(ParamSpec("SIM_ENGINE_MUL", 1.0, 0.0, 1.0,
                    doc="PWM scale of the SIM_ENGINE_FAIL motors: pwm' = (pwm - 1000) mul + 1000"))
    for name, msg_id in STREAM_PARAMS.items():
        hz = min(stream_rates_hz.get(msg_id, 0.0), control_rate_hz)
        t.add(ParamSpec(name, hz, 0.0, control_rate_hz,
                        doc=f"{mavftc.mavlink_map[msg_id].msgname} default rate per link (0 = off)",
                        units="Hz"))
    return t
