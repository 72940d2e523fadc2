"""What the SITL autopilot says: MAVLink messages built from the simulator's state, and when.

Owns: :class:`StreamScheduler` (per-message intervals in sim microseconds, one-shot requests,
the limits of SET_MESSAGE_INTERVAL) and :class:`TelemetryBuilder` (one function per message, of
its constructor's arguments for the hot ones, frames converted once through
:mod:`companion.model.frames`). Every message of a frame carries the frame's one sim-time stamp
(``time_boot_ms`` / ``time_usec``).
The hot messages (every frame, and the heartbeat) are also built as their payload for the wire
(:meth:`TelemetryBuilder.build_for_wire`, packed by :mod:`sitl.packer`).
Must not touch: sockets, the wall clock, the packet (sequence number, signing) and sending, the
simulator's internals (only the public members of ``sitl.sim.Simulator``).

Streams are phase-aligned to multiples of their interval (100 Hz streams fire on the same
ticks), so a 100 Hz ATTITUDE and LOCAL_POSITION_NED pair shares one stamp.
"""

from __future__ import annotations

import copy
import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from companion.mavlink.dialect import mavftc
from companion.mavlink.identity import SITL_FLIGHT_CUSTOM_VERSION
from companion.model.frames import euler_model_to_mavlink, flu_to_frd, nwu_to_ned
from sitl.commands import Home
from sitl.modes import ModeMachine
from sitl.packer import HOT_PACKERS, Packed
from sitl.units import CDEG_PER_DEG, CM_PER_M, DEGE7_PER_DEG, MM_PER_M, US_PER_MS, US_PER_S

C = mavftc
Msg = Any  # a generated MAVLink_*_message


def _array_len(cls: Any, field_name: str) -> int:
    """The length of an array field of a generated message class (the dialect's, not a copy)."""
    return int(dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))[field_name])


#: rotors FTC_COMPENSATION_STATE carries
COMP_STATE_ROTORS = _array_len(C.MAVLink_ftc_compensation_state_message, "rotor_effectiveness")
#: rotors FTC_SIM_TRUTH carries; a vehicle with more reports its first ones
TRUTH_ROTORS = _array_len(C.MAVLink_ftc_sim_truth_message, "rotor_omega_sq_offset")
ACTUATOR_CHANNELS = _array_len(C.MAVLink_actuator_output_status_message, "actuator")
ESC_CHANNELS = _array_len(C.MAVLink_esc_status_message, "rpm")
#: revolutions per minute in one rad/s
RPM_PER_RAD_S = 60.0 / (2.0 * math.pi)
SERVO_CHANNELS = sum(1 for f in C.MAVLink_servo_output_raw_message.fieldnames if f.startswith("servo"))
#: STATUSTEXT's text field: longer texts are cut there
STATUSTEXT_LEN = _array_len(C.MAVLink_statustext_message, "text")
#: SYS_STATUS scales: load in per mille, drop_rate_comm in centi-percent (both saturate there)
LOAD_FULL_PERMILLE = 1000
DROP_RATE_FULL_CPCT = 10000
UINT16_MAX = 0xFFFF
INT16_MIN, INT16_MAX = -(2**15), 2**15 - 1
#: HEARTBEAT.mavlink_version (the MAVLink protocol's, 3 since MAVLink 1.0)
MAVLINK_VERSION = 3
#: a stream schedule with nothing due has this as its next stamp [µs]
NEVER_US = 2**62
#: a requested interval this much (relative) below the control period still counts as the period
INTERVAL_TOLERANCE = 1e-6

#: streams the scheduler knows (SET_MESSAGE_INTERVAL works for these), default rates in Hz.
#: ``None`` = follow the scenario's output rate (``rates.output_hz``).
DEFAULT_RATES_HZ: dict[int, float | None] = {
    C.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    # before ATTITUDE: a frame's speeds are in the companion's sample of that frame
    C.MAVLINK_MSG_ID_ESC_STATUS: None,
    C.MAVLINK_MSG_ID_ATTITUDE: None,
    C.MAVLINK_MSG_ID_LOCAL_POSITION_NED: None,
    C.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: None,
    C.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS: None,
    C.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 10.0,
    C.MAVLINK_MSG_ID_SYS_STATUS: 2.0,
    C.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 2.0,
    C.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    C.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
    C.MAVLINK_MSG_ID_FTC_SIM_TRUTH: None,
}

SENSORS = (C.MAV_SYS_STATUS_SENSOR_3D_GYRO | C.MAV_SYS_STATUS_SENSOR_3D_ACCEL
           | C.MAV_SYS_STATUS_SENSOR_3D_MAG | C.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
           | C.MAV_SYS_STATUS_SENSOR_GPS | C.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
           | C.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION | C.MAV_SYS_STATUS_SENSOR_YAW_POSITION
           | C.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL | C.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
           | C.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | C.MAV_SYS_STATUS_AHRS | C.MAV_SYS_STATUS_PREARM_CHECK)

CAPABILITIES = (C.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | C.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | C.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
                | C.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED)


#: the longest interval a stream can be set to [µs]: slower than this, turn it off (-1)
MAX_STREAM_INTERVAL_US = 60 * US_PER_S
#: HEARTBEAT cannot be turned off or slowed past 1 Hz (MAVLink's rate, what every peer's link-loss
#: timer expects) nor sped up past 10 Hz by a request: it is how peers know the autopilot is alive
HEARTBEAT_INTERVAL_RANGE_US = (US_PER_S // 10, US_PER_S)


#: the stream schedule's int64 vector (:attr:`StreamScheduler.vector`): the next due stamp and
#: its mask (as a compiled advance left them), the streams, then per stream its next stamp, its
#: interval, and its next stamp before the last compiled advance
SCHED_FIRST, SCHED_MASK, SCHED_N = range(3)
SCHED_STREAMS = 3


class StreamScheduler:
    """Which message ids are due at a sim time; intervals in integer microseconds of sim time.

    ``min_interval_us`` is the control period: nothing changes faster than the controller runs,
    so a faster request is refused rather than silently clamped. Each stream's next stamp and
    interval live in :attr:`vector` (by the stream's place in :attr:`bit`), which a compiled
    frame-only wake advances itself (:func:`sitl.serve_kernel.advance_schedule`, then :meth:`took`).
    """

    def __init__(self, defaults_hz: dict[int, float], min_interval_us: int,
                 one_shot_ok: Callable[[int], bool] | None = None) -> None:
        self.min_interval_us = min_interval_us
        self._defaults_us = {m: _hz_to_us(hz) for m, hz in defaults_hz.items()}
        self.interval_us: dict[int, int] = dict(self._defaults_us)
        n = len(self.interval_us)
        self.vector = np.zeros(SCHED_STREAMS + 3 * n, dtype=np.int64)
        self.vector[SCHED_N] = n
        #: the vector's items as Python ints (numpy's own item access costs more)
        self._v = self.vector.data
        #: where each stream's next stamp is in the vector; its interval is n further on
        self._at = {m: SCHED_STREAMS + i for i, m in enumerate(self.interval_us)}
        self._n = n
        for m, iv in self.interval_us.items():
            self._v[self._at[m] + n] = iv
        self._pending: list[tuple[int, float]] = []
        self._one_shot_ok = one_shot_ok or (lambda m: m in self.interval_us)
        self.next_due_us = 0
        #: one bit per stream, in the order :meth:`due` lists them
        self.bit = {m: 1 << i for i, m in enumerate(self.interval_us)}
        #: the streams due at :attr:`next_due_us` as bits of :attr:`bit` (0 while a one-shot
        #: request is pending: then :meth:`due` lists more than the streams)
        self.next_due_mask = 0

    def set_rate_hz(self, msg_id: int, hz: float, now_us: int = 0) -> None:
        self._set(msg_id, _hz_to_us(hz), now_us)

    def set_interval_us(self, msg_id: int, interval_us: float, now_us: int | None = None) -> str | None:
        """MAV_CMD_SET_MESSAGE_INTERVAL semantics: -1 off, 0 default, else the interval. None = ok."""
        if msg_id not in self.interval_us:
            return f"Interval: message {msg_id} is not streamed"
        if msg_id == C.MAVLINK_MSG_ID_HEARTBEAT and interval_us != 0:
            lo, hi = HEARTBEAT_INTERVAL_RANGE_US
            if not lo <= interval_us <= hi:
                return f"Interval: HEARTBEAT stays within {lo:d}..{hi:d} us"
        if interval_us > MAX_STREAM_INTERVAL_US:
            return f"Interval: {interval_us:g} us is longer than {MAX_STREAM_INTERVAL_US:d} us (use -1: off)"
        if interval_us == -1:
            iv = 0
        elif interval_us == 0:
            iv = self._defaults_us[msg_id]
        elif interval_us < 0:
            return f"Interval: {interval_us:g} us is not valid"
        elif interval_us < self.min_interval_us * (1.0 - INTERVAL_TOLERANCE):
            return (f"Interval: {interval_us:g} us is faster than the control rate "
                    f"({US_PER_S / self.min_interval_us:g} Hz)")
        else:
            iv = int(round(interval_us))
        self._set(msg_id, iv, self._last_now_us if now_us is None else now_us)
        return None

    def request_once(self, msg_id: int, param2: float = 0.0) -> str | None:
        if not self._one_shot_ok(msg_id):
            return f"Request: message {msg_id} cannot be sent"
        self._pending.append((msg_id, param2))
        self.next_due_us = 0  # make the next poll look
        self.next_due_mask = 0
        return None

    _last_now_us = 0

    def __deepcopy__(self, memo: dict[int, Any]) -> StreamScheduler:
        # a memoryview does not copy: the copy's is made of its own vector
        twin = object.__new__(StreamScheduler)
        memo[id(self)] = twin
        for name, value in self.__dict__.items():
            if name != "_v":
                twin.__dict__[name] = copy.deepcopy(value, memo)
        twin._v = twin.vector.data
        return twin

    @property
    def next_us(self) -> dict[int, int]:
        """Each stream's next stamp [µs] (0 for a stream that is off)."""
        v = self._v
        return {m: v[i] for m, i in self._at.items()}

    def _set(self, msg_id: int, iv: int, now_us: int) -> None:
        self.interval_us[msg_id] = iv
        at = self._at[msg_id]
        self._v[at + self._n] = iv
        # phase-align to the interval so streams of one rate share frames (and stamps)
        self._v[at] = -(-now_us // iv) * iv if iv > 0 else 0
        self._recompute()

    def _recompute(self) -> None:
        v = self._v
        at = self._at
        due = [v[at[m]] for m, iv in self.interval_us.items() if iv > 0]
        self.next_due_us = min(due) if due else NEVER_US
        self.next_due_mask = 0
        for m, iv in self.interval_us.items():
            if iv > 0 and v[at[m]] == self.next_due_us:
                self.next_due_mask |= self.bit[m]
        if self._pending:
            self.next_due_us = 0
            self.next_due_mask = 0

    def due(self, now_us: int) -> list[tuple[int, float]]:
        """(msg_id, param2) to send at ``now_us``; advances each stream by whole intervals (and
        :attr:`next_due_us` with them, in the same pass: this runs at every frame)."""
        self._last_now_us = now_us
        out: list[tuple[int, float]] = []
        if self._pending:
            out, self._pending = self._pending, []
        self._move_on(now_us, out)
        return out

    def advance_due(self, now_us: int) -> None:
        """What :meth:`due` does to the streams at ``now_us``, listing nothing: for a caller that
        knows which messages are due (:attr:`next_due_mask`'s, at :attr:`next_due_us`)."""
        if self._pending:
            self.due(now_us)
            return
        self._last_now_us = now_us
        self._move_on(now_us, None)

    def took(self, now_us: int) -> None:
        """What :meth:`advance_due` does at ``now_us``, done by a compiled call on :attr:`vector`
        (:func:`sitl.serve_kernel.advance_schedule`): its answer taken over."""
        v = self._v
        self._last_now_us = now_us
        self.next_due_us = v[SCHED_FIRST]
        self.next_due_mask = v[SCHED_MASK]

    def untake(self) -> None:
        """Undo the last compiled advance (:meth:`took` not called): each stream's next stamp
        as it was before."""
        n = self._n
        s = SCHED_STREAMS
        self.vector[s:s + n] = self.vector[s + 2 * n:s + 3 * n]

    def _move_on(self, now_us: int, out: list[tuple[int, float]] | None) -> None:
        """Each stream due by ``now_us`` one interval on (listed in ``out`` unless None), then
        :attr:`next_due_us` and :attr:`next_due_mask` of what that leaves."""
        v = self._v
        at = self._at
        bit = self.bit
        first = NEVER_US
        mask = 0
        for m, iv in self.interval_us.items():
            if iv > 0:
                i = at[m]
                nxt = v[i]
                if nxt <= now_us:
                    if out is not None:
                        out.append((m, 0.0))
                    nxt += iv
                    if nxt <= now_us:  # fell behind (rate change, first frame): no burst of catch-up copies
                        nxt = (now_us // iv + 1) * iv
                    v[i] = nxt
                if nxt < first:
                    first = nxt
                    mask = bit[m]
                elif nxt == first:
                    mask |= bit[m]
        self.next_due_us = first
        self.next_due_mask = mask


def _hz_to_us(hz: float) -> int:
    return int(round(US_PER_S / hz)) if hz > 0 else 0


@dataclass
class LinkHealth:
    """What SYS_STATUS reports about the links and the loop."""

    errors_comm: int = 0
    drop_rate_comm_cpct: int = 0
    load_permille: int = 0


#: ESC_STATUS voltage and current: the simulated ESCs measure neither
_ESC_ZEROS = [0.0] * ESC_CHANNELS


class TelemetryBuilder:
    """Builds each message from the simulator at one stamp (the frame's)."""

    def __init__(self, sim: Any, modes: ModeMachine, home: Home, health: Callable[[], LinkHealth]) -> None:
        self.sim = sim
        self.modes = modes
        self.home = home
        self.health = health
        self.n_rotors = int(sim.n_rotors)
        self._frame_tick = -1
        self._meas: Any = None
        #: the frame's stamp: the sim instant the controller sampled and commanded [µs]
        self.stamp_us = 0
        #: the hot messages (every frame, and the heartbeat) by their constructor's arguments: the
        #: endpoint packs those straight to a payload (sitl.packer), no message object in between
        self._hot: dict[int, tuple[Any, Callable[[], tuple[Any, ...]]]] = {
            C.MAVLINK_MSG_ID_HEARTBEAT: (C.MAVLink_heartbeat_message, self.heartbeat_args),
            C.MAVLINK_MSG_ID_ATTITUDE: (C.MAVLink_attitude_message, self.attitude_args),
            C.MAVLINK_MSG_ID_LOCAL_POSITION_NED: (C.MAVLink_local_position_ned_message,
                                                  self.local_position_ned_args),
            C.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: (C.MAVLink_servo_output_raw_message,
                                                self.servo_output_raw_args),
            C.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS: (C.MAVLink_actuator_output_status_message,
                                                      self.actuator_output_status_args),
            C.MAVLINK_MSG_ID_FTC_SIM_TRUTH: (C.MAVLink_ftc_sim_truth_message, self.sim_truth_args),
            C.MAVLINK_MSG_ID_ESC_STATUS: (C.MAVLink_esc_status_message, self.esc_status_args),
        }
        self._hot_packed = {m: (HOT_PACKERS[cls], args) for m, (cls, args) in self._hot.items()}
        self.builders: dict[int, Callable[[], Msg]] = {
            **{m: functools.partial(self._hot_message, m) for m in self._hot},
            C.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self.global_position_int,
            C.MAVLINK_MSG_ID_SYS_STATUS: self.sys_status,
            C.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self.extended_sys_state,
            C.MAVLINK_MSG_ID_HOME_POSITION: self.home_position,
            C.MAVLINK_MSG_ID_SYSTEM_TIME: self.system_time,
            C.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self.autopilot_version,
        }

    def can_build(self, msg_id: int) -> bool:
        return msg_id in self.builders or msg_id == C.MAVLINK_MSG_ID_MESSAGE_INTERVAL

    def build(self, msg_id: int) -> Msg | None:
        """The message for the current frame (MESSAGE_INTERVAL is per link: the endpoint builds it)."""
        b = self.builders.get(msg_id)
        return b() if b is not None else None

    def build_for_wire(self, msg_id: int) -> Msg | Packed | None:
        """What a link sends for ``msg_id`` in the current frame: a hot message as its payload
        (packed once, sequence number and signature per link), any other as the message."""
        hot = self._hot_packed.get(msg_id)
        if hot is not None:
            packer, args = hot
            return Packed(packer, packer.payload_of_args(args()))
        return self.build(msg_id)

    # -- frame cache: one measurement sample per tick ---------------------------------------
    def begin_frame(self, stamp_us: int) -> None:
        self.stamp_us = stamp_us
        self._pwm = None

    _pwm: tuple[float, ...] | None = None

    def _pwm_us(self) -> tuple[float, ...]:
        if self._pwm is None:  # SERVO_OUTPUT_RAW and ACTUATOR_OUTPUT_STATUS share one conversion
            self._pwm = tuple(self.sim.rotor_pwm_us)
        return self._pwm

    @property
    def time_boot_ms(self) -> int:
        return self.stamp_us // US_PER_MS

    def _m(self) -> Any:
        if self._frame_tick != self.sim.tick:
            self._frame_tick = self.sim.tick
            self._meas = self.sim.measurement()
        return self._meas

    # -- messages ---------------------------------------------------------------------------
    def heartbeat_args(self) -> tuple[Any, ...]:
        base = C.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.modes.armed:
            base |= C.MAV_MODE_FLAG_SAFETY_ARMED
        return (C.MAV_TYPE_QUADROTOR, C.MAV_AUTOPILOT_GENERIC, base, int(self.modes.mode),
                self.modes.system_status(), MAVLINK_VERSION)

    def attitude_args(self) -> tuple[Any, ...]:
        m = self._m()
        roll, pitch, yaw = euler_model_to_mavlink(*m.euler_rad)
        p, q, r = flu_to_frd(m.rates_rad_s)
        return (self.time_boot_ms, roll, pitch, yaw, p, q, r)

    def local_position_ned_args(self) -> tuple[Any, ...]:
        m = self._m()
        x, y, z = nwu_to_ned(m.pos_m)
        vx, vy, vz = nwu_to_ned(m.vel_m_s)
        return (self.time_boot_ms, x, y, z, vx, vy, vz)

    def servo_output_raw_args(self) -> tuple[Any, ...]:
        pwm = [int(round(p)) for p in self._pwm_us()[:SERVO_CHANNELS]]
        pwm += [0] * (SERVO_CHANNELS - len(pwm))
        return (self.stamp_us & 0xFFFFFFFF, 0, *pwm)

    def actuator_output_status_args(self) -> tuple[Any, ...]:
        pwm = list(self._pwm_us()[:ACTUATOR_CHANNELS])
        return (self.stamp_us, (1 << len(pwm)) - 1, pwm + [0.0] * (ACTUATOR_CHANNELS - len(pwm)))

    def _hot_message(self, msg_id: int) -> Msg:
        cls, args = self._hot[msg_id]
        return cls(*args())

    def esc_status_args(self) -> tuple[Any, ...]:
        """ESC_STATUS, the ESCs' measured speeds: each rotor's ω that produces its thrust (√ of the
        ω² acting after the faults: a rotor the fault stops reports 0), first ESC_CHANNELS rotors."""
        w2s = self.sim.rotor_omega_sq_effective[:ESC_CHANNELS]
        w = [round(math.sqrt(w2) * RPM_PER_RAD_S) for w2 in w2s]
        pad = [0] * (ESC_CHANNELS - len(w))
        return (0, self.stamp_us, w + pad, _ESC_ZEROS, _ESC_ZEROS)

    def global_position_int(self) -> Msg:
        m = self._m()
        n, e, d = nwu_to_ned(m.pos_m)
        lat, lon = self.home.to_global(n, e)
        vn, ve, vd = nwu_to_ned(m.vel_m_s)
        hdg = math.degrees(euler_model_to_mavlink(*m.euler_rad)[2]) % 360.0
        return C.MAVLink_global_position_int_message(
            self.time_boot_ms, int(round(lat * DEGE7_PER_DEG)), int(round(lon * DEGE7_PER_DEG)),
            int(round((self.home.alt_m - d) * MM_PER_M)), int(round(-d * MM_PER_M)),
            _i16(vn * CM_PER_M), _i16(ve * CM_PER_M), _i16(vd * CM_PER_M),
            int(round(hdg * CDEG_PER_DEG)) % int(360 * CDEG_PER_DEG))

    def sys_status(self) -> Msg:
        health = SENSORS
        if self.sim.crashed:
            health &= ~C.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
        # common.xml: "Pre-arm check status. Always healthy when armed." Disarmed: healthy when
        # arming would be accepted (on the ground, not crashed).
        if not self.modes.armed and not self.modes.can_arm().ok:
            health &= ~C.MAV_SYS_STATUS_PREARM_CHECK
        h = self.health()
        # voltage UINT16_MAX, current and remaining -1: "not sent" (no battery is simulated)
        load = min(h.load_permille, LOAD_FULL_PERMILLE)
        drop = min(h.drop_rate_comm_cpct, DROP_RATE_FULL_CPCT)
        return C.MAVLink_sys_status_message(SENSORS, SENSORS, health, load, UINT16_MAX, -1, -1, drop,
                                            min(h.errors_comm, UINT16_MAX), 0, 0, 0, 0)

    def extended_sys_state(self) -> Msg:
        return C.MAVLink_extended_sys_state_message(C.MAV_VTOL_STATE_UNDEFINED, self.modes.landed_state())

    def home_position(self) -> Msg:
        h = self.home
        return C.MAVLink_home_position_message(int(round(h.lat_deg * DEGE7_PER_DEG)),
                                               int(round(h.lon_deg * DEGE7_PER_DEG)),
                                               int(round(h.alt_m * MM_PER_M)), 0.0, 0.0, 0.0,
                                               [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, self.stamp_us)

    def system_time(self) -> Msg:
        # no wall-clock date in a simulation: time_unix_usec 0 means "unknown" in MAVLink
        return C.MAVLink_system_time_message(0, self.time_boot_ms)

    def sim_truth_args(self) -> tuple[Any, ...]:
        tr = self.sim.truth()
        st = self.sim.state
        n = self.n_rotors
        pad = [0.0] * (TRUTH_ROTORS - min(n, TRUTH_ROTORS))
        return (
            self.stamp_us, self.time_boot_ms, list(tr.u_offset), n,
            list(tr.rotor_omega_sq_offset[:TRUTH_ROTORS]) + pad,
            list(tr.rotor_effectiveness[:TRUTH_ROTORS]) + pad,
            list(nwu_to_ned(st.pos_m)), list(nwu_to_ned(st.vel_m_s)),
            list(euler_model_to_mavlink(*st.euler_rad)), 1 if self.sim.crashed else 0)

    def autopilot_version(self) -> Msg:
        # flight_custom_version carries the signature the companion recognises the SITL by
        return C.MAVLink_autopilot_version_message(CAPABILITIES, 0x00010000, 0, 0, 0,
                                                   list(SITL_FLIGHT_CUSTOM_VERSION), [0] * 8,
                                                   [0] * 8, 0, 0, 0x6D6176667463)  # uid "mavftc"

    @staticmethod
    def compensation_state(time_boot_ms: int, comp: Any) -> Msg:
        """FTC_COMPENSATION_STATE of ``comp`` (a :class:`sitl.endpoint.CompensationInForce`)."""
        eff = list(comp.effectiveness or ())
        n = len(eff)
        width = COMP_STATE_ROTORS
        return C.MAVLink_ftc_compensation_state_message(
            time_boot_ms, comp.estimate_ms, comp.strategy, comp.source[0], comp.source[1],
            list(comp.u_offset), min(n, width), (eff + [1.0] * width)[:width], int(comp.failsafe))

    @staticmethod
    def statustext(severity: int, text: str) -> Msg:
        return C.MAVLink_statustext_message(severity, text.encode("ascii", errors="replace")[:STATUSTEXT_LEN])


def _i16(v: float) -> int:
    return max(INT16_MIN, min(INT16_MAX, int(round(v))))
