"""COMMAND_LONG / COMMAND_INT dispatch for the SITL autopilot: every command gets one result.

Owns: the command table (which MAV_CMD does what), argument checks (NaN means "default" where
MAVLink says so; infinities and out-of-range values are refused), the duplicate detection of
the command protocol's retransmissions, and run-time fault injection (MAV_CMD_INJECT_FAILURE).
Must not touch: sockets and encoding (the endpoint sends the COMMAND_ACK and STATUSTEXT this
returns), the wall clock (the endpoint passes ``wall_s``), the simulator's internals.

Retransmissions: a sender that gets no ACK repeats the command with ``confirmation`` + 1. The
same command with the same parameters from the same sender, a higher confirmation, within
:data:`DUPLICATE_WINDOW_S` of wall time is answered with the cached result and not run again.
The window is wall time because retries are timed on the sender's wall clock.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

from companion.mavlink.dialect import mavftc
from companion.model.frames import yaw_mavlink_to_model
from sitl.faults import Fault, Kind
from sitl.modes import FORCE_DISARM_MAGIC, STANDARD_MODES, Mode, ModeMachine, Outcome, px4_custom_mode
from sitl.params import ParamTable
from sitl.units import DEGE7_PER_DEG

C = mavftc
ACCEPTED = C.MAV_RESULT_ACCEPTED
TEMPORARILY_REJECTED = C.MAV_RESULT_TEMPORARILY_REJECTED
DENIED = C.MAV_RESULT_DENIED
UNSUPPORTED = C.MAV_RESULT_UNSUPPORTED
FAILED = C.MAV_RESULT_FAILED

DUPLICATE_WINDOW_S = 5.0
INT32_MAX = 2**31 - 1
#: a reposition target further than this from the vehicle, or outside this height window above home,
#: is refused as a typo rather than flown
REPOSITION_MAX_M = 5000.0
REPOSITION_UP_MIN_M = -10.0
REPOSITION_UP_MAX_M = 1000.0
EARTH_RADIUS_M = 6_378_137.0
DEG_PER_DEGE7 = 1.0 / DEGE7_PER_DEG

#: The companion's rotor-loss landing (ROTOR_LOSS mode): param1 the lost rotor (1..n), param2 the
#: descent speed [m/s] (NaN: the scenario's). A user-range MAV_CMD: common.xml has no such command.
MAV_CMD_ROTOR_LOSS_LAND = C.MAV_CMD_USER_1
#: the senders that may command it: MAV_COMP_ID_ONBOARD_COMPUTER .. ONBOARD_COMPUTER4
ROTOR_LOSS_SENDER_COMPIDS = range(C.MAV_COMP_ID_ONBOARD_COMPUTER, C.MAV_COMP_ID_ONBOARD_COMPUTER4 + 1)
MAX_DESCENT_SPEED_M_S = 3.0

FAILURE_UNIT_SYSTEM_MOTOR = 101
FAILURE_TYPE_OK = 0
FAILURE_TYPE_OFF = 1
FAILURE_TYPE_STUCK = 2


class Streams(Protocol):
    """What the commands need from the telemetry scheduler (sitl.telemetry.StreamScheduler)."""

    def set_interval_us(self, msg_id: int, interval_us: float) -> str | None: ...

    def request_once(self, msg_id: int, param2: float) -> str | None: ...


@dataclass(frozen=True)
class Home:
    """The local origin on the globe: model (0, 0, 0) is here, at ``alt_m`` above mean sea level."""

    lat_deg: float = 47.397742
    lon_deg: float = 8.545594
    alt_m: float = 488.0

    def to_local_nwu(self, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        """Equirectangular: exact enough within a few km of home."""
        north = math.radians(lat_deg - self.lat_deg) * EARTH_RADIUS_M
        east = math.radians(lon_deg - self.lon_deg) * EARTH_RADIUS_M * math.cos(math.radians(self.lat_deg))
        return north, -east

    def to_global(self, north_m: float, east_m: float) -> tuple[float, float]:
        lat = self.lat_deg + math.degrees(north_m / EARTH_RADIUS_M)
        lon = self.lon_deg + math.degrees(east_m / (EARTH_RADIUS_M * math.cos(math.radians(self.lat_deg))))
        return lat, lon


@dataclass(frozen=True)
class CommandIn:
    """One received command. For COMMAND_INT, p5/p6 are the integer x/y and ``frame`` is set."""

    command: int
    params: tuple[float, float, float, float, float, float, float]
    source: tuple[int, int]
    confirmation: int = 0
    frame: int | None = None

    @property
    def is_int(self) -> bool:
        return self.frame is not None


@dataclass(frozen=True)
class CommandReply:
    result: int
    text: tuple[int, str] | None = None
    duplicate: bool = False


@dataclass
class _Seen:
    key: bytes
    confirmation: int
    wall_s: float
    reply: CommandReply


@dataclass
class CommandStats:
    executed: int = 0
    duplicates: int = 0
    by_result: dict[int, int] = field(default_factory=dict)


Handler = Callable[[CommandIn], Outcome]


class CommandDispatcher:
    """Maps MAV_CMD ids to actions on the mode machine, parameters, streams and simulator."""

    def __init__(self, sim: Any, modes: ModeMachine, params: ParamTable, home: Home) -> None:
        self.sim = sim
        self.modes = modes
        self.params = params
        self._streams: Streams | None = None
        self.home = home
        self.n_rotors = int(sim.n_rotors)
        self._seen: dict[tuple[int, int, int], _Seen] = {}
        self.stats = CommandStats()
        self._handlers: dict[int, Handler] = {
            C.MAV_CMD_COMPONENT_ARM_DISARM: self._arm_disarm,
            C.MAV_CMD_NAV_TAKEOFF: self._takeoff,
            C.MAV_CMD_NAV_LAND: lambda c: self.modes.land(),
            C.MAV_CMD_NAV_LOITER_UNLIM: lambda c: self.modes.hold_at(None),
            C.MAV_CMD_DO_SET_MODE: self._set_mode,
            C.MAV_CMD_DO_SET_STANDARD_MODE: self._set_standard_mode,
            C.MAV_CMD_DO_REPOSITION: self._reposition,
            C.MAV_CMD_MISSION_START: lambda c: self.modes.mission_start(self.sim.time_s),
            C.MAV_CMD_SET_MESSAGE_INTERVAL: self._set_message_interval,
            C.MAV_CMD_REQUEST_MESSAGE: self._request_message,
            C.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
                lambda c: self._request(C.MAVLINK_MSG_ID_AUTOPILOT_VERSION),
            C.MAV_CMD_GET_HOME_POSITION: lambda c: self._request(C.MAVLINK_MSG_ID_HOME_POSITION),
            C.MAV_CMD_INJECT_FAILURE: self._inject_failure,
            MAV_CMD_ROTOR_LOSS_LAND: self._rotor_loss_land,
        }

    @property
    def supported(self) -> tuple[int, ...]:
        return tuple(self._handlers)

    def handle(self, cmd: CommandIn, wall_s: float, streams: Streams) -> CommandReply:
        """Run (or recognise as a retransmission) one command; ``streams`` are the sender link's."""
        self._streams = streams
        key = (cmd.source[0], cmd.source[1], cmd.command)
        fingerprint = struct.pack("<7d", *cmd.params) + bytes([cmd.frame if cmd.frame is not None else 255])
        prev = self._seen.get(key)
        if (prev is not None and prev.key == fingerprint and cmd.confirmation > prev.confirmation
                and wall_s - prev.wall_s < DUPLICATE_WINDOW_S):
            prev.confirmation = cmd.confirmation
            self.stats.duplicates += 1
            return CommandReply(prev.reply.result, None, duplicate=True)
        reply = self._execute(cmd)
        self._seen[key] = _Seen(fingerprint, cmd.confirmation, wall_s, reply)
        self.stats.executed += 1
        self.stats.by_result[reply.result] = self.stats.by_result.get(reply.result, 0) + 1
        return reply

    def _execute(self, cmd: CommandIn) -> CommandReply:
        handler = self._handlers.get(cmd.command)
        if handler is None:
            return CommandReply(UNSUPPORTED)
        if any(math.isinf(p) for p in cmd.params):
            why = f"Command {cmd.command}: infinite parameter"
            return CommandReply(DENIED, (C.MAV_SEVERITY_WARNING, why))
        out = handler(cmd)
        text = None
        if not out.ok and out.reason:
            text = (C.MAV_SEVERITY_WARNING, out.reason)
        return CommandReply(out.result, text)

    # -- handlers ----------------------------------------------------------------------------
    def _arm_disarm(self, c: CommandIn) -> Outcome:
        p1, p2 = c.params[0], c.params[1]
        force = p2 == FORCE_DISARM_MAGIC
        if p1 == 1.0:
            return self.modes.arm(self.sim.time_s, force=force)
        if p1 == 0.0:
            return self.modes.disarm(force=force)
        return Outcome(DENIED, f"Arm: param1 must be 0 or 1, got {p1:g}")

    def _takeoff(self, c: CommandIn) -> Outcome:
        alt = c.params[6]
        if not math.isnan(alt) and c.frame in (C.MAV_FRAME_GLOBAL, C.MAV_FRAME_GLOBAL_INT):
            alt -= self.home.alt_m  # AMSL in the global frame, as PX4 reads it
        return self.modes.takeoff(None if math.isnan(alt) else alt)

    def _mode_from_do_set_mode(self, p1: float, p2: float, p3: float) -> Mode | None:
        if math.isnan(p2):
            return None
        main = int(p2)
        if main > 0xFF:  # a whole custom_mode, as our HEARTBEAT shows it
            return Mode.from_custom_mode(main)
        sub = 0 if math.isnan(p3) else int(p3)
        return Mode.from_custom_mode(px4_custom_mode(main, sub))

    def _set_mode(self, c: CommandIn) -> Outcome:
        p1, p2, p3 = c.params[0], c.params[1], c.params[2]
        if math.isnan(p1) or not int(p1) & C.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return Outcome(DENIED, "Mode: only custom modes (param1 needs CUSTOM_MODE_ENABLED)")
        mode = self._mode_from_do_set_mode(p1, p2, p3)
        if mode is None:
            return Outcome(DENIED, f"Mode: unknown custom mode {p2:g}/{p3:g}")
        return self.modes.set_mode(mode, self.sim.time_s)

    def _set_standard_mode(self, c: CommandIn) -> Outcome:
        p1 = c.params[0]
        mode = None if math.isnan(p1) else STANDARD_MODES.get(int(p1))
        if mode is None:
            # MAVLink: a standard mode the vehicle does not support is answered FAILED
            return Outcome(FAILED, f"Mode: standard mode {p1:g} not supported")
        return self.modes.set_mode(mode, self.sim.time_s)

    def _reposition(self, c: CommandIn) -> Outcome:
        p = c.params
        pos = self.sim.state.pos_m
        north, west = float(pos[0]), float(pos[1])
        if c.is_int:
            x, y = int(p[4]), int(p[5])
            if x != INT32_MAX and y != INT32_MAX and (x != 0 or y != 0):
                north, west = self.home.to_local_nwu(x * DEG_PER_DEGE7, y * DEG_PER_DEGE7)
        elif not (math.isnan(p[4]) or math.isnan(p[5])) and (p[4] != 0.0 or p[5] != 0.0):
            north, west = self.home.to_local_nwu(p[4], p[5])
        up = float(pos[2])
        if not math.isnan(p[6]):
            up = p[6] - self.home.alt_m if c.frame in (C.MAV_FRAME_GLOBAL, C.MAV_FRAME_GLOBAL_INT) else p[6]
        if (math.hypot(north - pos[0], west - pos[1]) > REPOSITION_MAX_M
                or not REPOSITION_UP_MIN_M < up < REPOSITION_UP_MAX_M):
            return Outcome(DENIED, "Reposition: target too far from home")
        yaw = None if math.isnan(p[3]) else yaw_mavlink_to_model(math.radians(p[3]))  # heading in deg
        return self.modes.goto((north, west, up), yaw)

    def _set_message_interval(self, c: CommandIn) -> Outcome:
        msg_id, interval_us = c.params[0], c.params[1]
        if math.isnan(msg_id) or math.isnan(interval_us):
            return Outcome(DENIED, "Interval: message id and interval are required")
        err = self._link_streams().set_interval_us(int(msg_id), interval_us)
        return OK_ if err is None else Outcome(DENIED, err)

    def _request_message(self, c: CommandIn) -> Outcome:
        if math.isnan(c.params[0]):
            return Outcome(DENIED, "Request: message id is required")
        return self._request(int(c.params[0]), c.params[1])

    def _request(self, msg_id: int, param2: float = 0.0) -> Outcome:
        err = self._link_streams().request_once(msg_id, param2)
        return OK_ if err is None else Outcome(DENIED, err)

    def _link_streams(self) -> Streams:
        if self._streams is None:
            raise RuntimeError("handle() sets the sender's streams before any handler runs")
        return self._streams

    # -- fault injection ---------------------------------------------------------------------
    def _rotor_loss_land(self, c: CommandIn) -> Outcome:
        if c.source[1] not in ROTOR_LOSS_SENDER_COMPIDS:
            return Outcome(DENIED, f"Rotor loss: only a companion may command it (component {c.source[1]})")
        rotor, speed = c.params[0], c.params[1]
        if math.isnan(rotor) or rotor != int(rotor) or not 1 <= rotor <= self.n_rotors:
            return Outcome(DENIED, f"Rotor loss: param1 must be a rotor 1..{self.n_rotors}, got {rotor:g}")
        if not math.isnan(speed) and not 0.0 < speed <= MAX_DESCENT_SPEED_M_S:
            return Outcome(DENIED, f"Rotor loss: descent speed {speed:g} outside "
                                   f"(0, {MAX_DESCENT_SPEED_M_S:g}] m/s")
        return self.modes.rotor_loss_land(int(rotor), None if math.isnan(speed) else speed)

    def _inject_failure(self, c: CommandIn) -> Outcome:
        unit, ftype, instance = c.params[0], c.params[1], c.params[2]
        if self.params.get_int("SYS_FAILURE_EN") != 1:
            return Outcome(DENIED, "Failure injection disabled: set SYS_FAILURE_EN to 1")
        if math.isnan(unit) or int(unit) != FAILURE_UNIT_SYSTEM_MOTOR:
            return Outcome(UNSUPPORTED, f"Failure: unit {unit:g} not simulated (motors only, 101)")
        inst = 0 if math.isnan(instance) else int(instance)
        if not 0 <= inst <= self.n_rotors:
            return Outcome(DENIED, f"Failure: no motor {inst} (1..{self.n_rotors}, 0 = all)")
        rotors = list(range(1, self.n_rotors + 1)) if inst == 0 else [inst]
        kind = None if math.isnan(ftype) else int(ftype)
        if kind == FAILURE_TYPE_OK:
            self._clear_motor_faults(rotors)
            self.modes.say(C.MAV_SEVERITY_NOTICE, f"Failure cleared: motor {inst or 'all'}")
            return OK_
        if kind not in (FAILURE_TYPE_OFF, FAILURE_TYPE_STUCK):
            return Outcome(UNSUPPORTED, f"Failure: type {ftype:g} not simulated for motors "
                                        "(OK 0, OFF 1, STUCK 2; partial: SIM_ENGINE_MUL)")
        t = self.sim.time_s
        fault_kind: Kind = "total_loss" if kind == FAILURE_TYPE_OFF else "stuck"
        for r in rotors:
            self.sim.add_fault(Fault(target="rotor", kind=fault_kind, rotor=r, start_s=t))
        what = "off" if kind == FAILURE_TYPE_OFF else "stuck"
        self.modes.say(C.MAV_SEVERITY_WARNING, f"Failure injected: motor {inst or 'all'} {what}")
        return OK_

    def _clear_motor_faults(self, rotors: list[int]) -> None:
        for r in rotors:
            self.sim.clear_faults(r)
        # "OK" means the motor works again: drop its SIM_ENGINE_MUL scaling as well (the
        # parameter's hook updates sim.engine_mul)
        mask = self.params.get_int("SIM_ENGINE_FAIL")
        for r in rotors:
            mask &= ~(1 << (r - 1))
        self.params.set("SIM_ENGINE_FAIL", mask)


OK_ = Outcome(ACCEPTED)
