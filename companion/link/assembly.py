"""Frame assembly: ATTITUDE + LOCAL_POSITION_NED + actuator outputs → one typed sample (with the
ESCs' measured speeds, ESC_STATUS, when the autopilot streams them).

Owns: putting the parts of one telemetry frame together on the autopilot's clock (duplicates,
out-of-order and late parts dropped and counted, a reboot when time jumps back, a gap when the
spacing jumps up), converting them to the model's frames (via :mod:`companion.model.frames`,
the only place that converts), the commanded ω² (:mod:`companion.link.omega`) and U (the mixer)
of each sample, and the filters a plugin gave (an actuator filter; the link's own contact
judgement, :mod:`companion.link.ground`). Must not touch: sockets, pymavlink, the link's state
machine (it says whether the link is connected through :attr:`FrameAssembler.connected`).

Jitter: once a telemetry message has arrived out of order (older than the newest stamp seen),
every telemetry message first enters a reorder buffer keyed by its autopilot stamp and is
released, in stamp order, once a message ``reorder_window_ms`` newer has been seen (or at a
replay's end, or dropped when the link is lost): parts that arrive out of order within the
window are put back in order instead of being dropped; older ones, and duplicates, are still
dropped and counted by the rules below. Until then (an in-order link) messages go straight
through: no latency. The cost once open is ``reorder_window_ms`` of autopilot time between a
message's arrival and its sample.

ESC_STATUS is optional and not a part a frame waits for: a sample carries the newest speeds of
every rotor when each is no older than ``max_hold_ms`` (the project's SITL sends them ahead of the
frame's ATTITUDE, so they are that frame's), else none (``Sample.rotor_speed_rad_s`` None).

A frame is complete once both parts are at least as new as its attitude: nothing newer for this
stamp can come (the project's SITL stamps a whole frame alike, so this is exact); otherwise the
next ATTITUDE emits it with the parts held (no older than ``max_hold_ms``).
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from companion.adapters.plugin import ActuatorFilter
from companion.link.ground import GroundJudge
from companion.link.omega import PwmToOmegaSq
from companion.link.records import MS_PER_S, US_PER_MS, LinkConfig, LinkEvent, LinkStats, PollResult
from companion.link.streams import StreamMonitor
from companion.link.transport import (
    MSG_ACTUATOR_OUTPUT_STATUS,
    MSG_ATTITUDE,
    MSG_LOCAL_POSITION_NED,
    MSG_SERVO_OUTPUT_RAW,
)
from companion.mavlink.dialect import mavftc
from companion.model import frames
from companion.model.mixer import Mixer
from companion.samples import Sample

#: ``all(map(_isfinite, values))``: the finiteness check of every telemetry message, its loop in C.
_isfinite = math.isfinite
#: Weight of each new spacing in the nominal sample period's running average (memory ~20 samples):
#: slow enough that one late frame does not move it, fast enough to follow a rate change.
PERIOD_SMOOTHING = 0.05
#: What the autopilot reports while it lands or has landed (Sample.landing_reported)
LANDING_OR_LANDED = (mavftc.MAV_LANDED_STATE_LANDING, mavftc.MAV_LANDED_STATE_ON_GROUND)
#: rad/s in one revolution per minute (ESC_STATUS.rpm)
RAD_S_PER_RPM = 2.0 * math.pi / 60.0
#: SERVO_OUTPUT_RAW.time_usec is uint32: it wraps every 2³² µs (71.6 min).
USEC32_BITS = 32


def landed_flags(landed_state: int) -> tuple[bool | None, bool | None]:
    """What a sample carries of the autopilot's landed state: (on the ground, landing or landed),
    both None while it is undefined (nothing said yet)."""
    if landed_state == mavftc.MAV_LANDED_STATE_UNDEFINED:
        return None, None
    return landed_state == mavftc.MAV_LANDED_STATE_ON_GROUND, landed_state in LANDING_OR_LANDED


@dataclass(slots=True)  # not frozen: one per sample; nothing mutates it
class _Attitude:
    t_ms: int
    euler: frames.Vec3
    rates: frames.Vec3


class FrameAssembler:
    """One link's frame assembly (see the module docstring); the link feeds it decoded values."""

    def __init__(self, config: LinkConfig, n_rotors: int, mixer: Mixer, omega: PwmToOmegaSq,
                 stats: LinkStats, events: list[LinkEvent], streams: StreamMonitor,
                 ground: GroundJudge) -> None:
        self.config = config
        # the config's limits as attributes: read for every message
        self._max_hold_ms = config.max_hold_ms
        self._gap_factor = config.gap_factor
        self._reboot_backstep_ms = config.reboot_backstep_ms
        self._n_rotors = n_rotors
        self._mixer = mixer
        self.omega = omega
        self.stats = stats
        self._events = events
        self._streams = streams
        self.ground = ground
        #: Set by the plugin: a filter of the motor outputs, and whether contact is judged here.
        self.actuator_filter: ActuatorFilter | None = None
        self.judge_contact = False
        #: Kept by the link: whether it is connected (no sample while lost), the autopilot's armed
        #: and landed states.
        self.connected = False
        self.armed = False
        self.landed_state = mavftc.MAV_LANDED_STATE_UNDEFINED
        #: Tilted beyond 60° and still for 2 s (autopilot time): on the ground whatever it reports.
        self.flipped_on_ground = False
        self.t_latest_ms = 0  # newest autopilot time seen in any accepted telemetry
        self._pending: _Attitude | None = None
        self._pos_t_ms = -1
        self._act_t_ms = -1
        self._pos: frames.Vec3 = (0.0, 0.0, 0.0)
        self._vel: frames.Vec3 = (0.0, 0.0, 0.0)
        self._omega_sq: tuple[float, ...] = ()
        self.have_actuator_status = False
        self._last_sample_ms = -1
        self._period_ms = 0.0
        #: The reorder window in force: 0 until the first out-of-order message, then the config's
        self._window_ms = 0
        self._max_window_ms = config.reorder_window_ms
        #: The reorder buffer: (stamp ms, arrival number, handler, its arguments)
        self._held: list[tuple[int, int, Callable[..., None], tuple[Any, ...]]] = []
        self._held_seq = 0
        self._releasing = False  # a held message is being handled (it must not be held again)
        #: Newest stamp that entered the buffer (-1: none since the last reset)
        self.t_newest_ms = -1
        self.reset()

    def reset(self) -> None:
        """Forget the frame being assembled and the spacing (after a silence or a reboot)."""
        self._pending = None
        self._pos_t_ms = -1
        self._act_t_ms = -1
        self._pos = (0.0, 0.0, 0.0)
        self._vel = (0.0, 0.0, 0.0)
        self._omega_sq = (0.0,) * self._n_rotors
        self._esc_rad_s = [0.0] * self._n_rotors
        self._esc_t_ms = [-1] * self._n_rotors
        self.have_actuator_status = False
        self._last_sample_ms = -1
        self._period_ms = 0.0
        self._held.clear()
        self.t_newest_ms = -1

    def drop_pending(self) -> None:
        """The link was lost: a pending frame (or a held message) would be stale by the time
        anything could act on it."""
        self._pending = None
        self._held.clear()
        self.t_newest_ms = -1

    def flush(self, out: PollResult) -> None:
        """Release the reorder buffer and emit the frame being assembled with what is held (a
        replay's last frame)."""
        self.flush_held(out)
        if self._pending is not None:
            self._emit(self._pending, out, exact=False)

    # -- pymavlink message objects (serial, TCP, tlog, signed) ------------------------------
    def on_position(self, m: Any, out: PollResult) -> None:
        self.position((int(m.time_boot_ms), float(m.x), float(m.y), float(m.z), float(m.vx),
                       float(m.vy), float(m.vz)), out)

    def on_servo_raw(self, m: Any, out: PollResult) -> None:
        raw = (m.servo1_raw, m.servo2_raw, m.servo3_raw, m.servo4_raw, m.servo5_raw,
               m.servo6_raw, m.servo7_raw, m.servo8_raw)
        self.servo_raw(int(m.time_usec), int(m.port), raw, out)

    def on_actuator_status(self, m: Any, out: PollResult) -> None:
        self.actuator_status(int(m.time_usec), [float(v) for v in m.actuator[: self._n_rotors]], out)

    def on_esc_status(self, m: Any) -> None:
        self.esc_status(m.time_usec, m.index, m.rpm)

    # -- the hot telemetry in wire order (the link's own decode: floats already) --------------
    # One call per message from the link's table of hot handlers, no adapter between.
    def actuator_status_wire(self, v: tuple[Any, ...], out: PollResult) -> None:
        """ACTUATOR_OUTPUT_STATUS: time_usec, active, actuator[32] (only the motors' are used)."""
        self.actuator_status(v[0], v[2:2 + self._n_rotors], out)

    def esc_status_wire(self, v: tuple[Any, ...], out: PollResult) -> None:
        """ESC_STATUS: time_usec, rpm[4], voltage[4], current[4], index."""
        self.esc_status(v[0], v[13], v[1:5])

    def servo_raw_wire(self, v: tuple[Any, ...], out: PollResult) -> None:
        """SERVO_OUTPUT_RAW: time_usec, servo1..8, port, servo9..16."""
        self.servo_raw(v[0], v[9], v[1:9], out)

    def esc_status(self, time_usec: int, index: int, rpms: Sequence[int]) -> None:
        """ESC_STATUS: the measured speeds of ESCs index..index+3 (|rpm|, either turning sense)."""
        t = int(time_usec) // US_PER_MS
        first = int(index)
        speeds, stamps = self._esc_rad_s, self._esc_t_ms
        for k, rpm in enumerate(rpms):
            i = first + k
            if i < self._n_rotors:
                speeds[i] = abs(float(rpm)) * RAD_S_PER_RPM
                stamps[i] = t

    def _esc_speeds(self, t: int) -> tuple[float, ...] | None:
        oldest = min(self._esc_t_ms)
        if oldest < 0 or t - oldest > self._max_hold_ms or oldest > t:
            return None
        return tuple(self._esc_rad_s)

    def on_attitude(self, m: Any, out: PollResult) -> None:
        self.attitude((int(m.time_boot_ms), float(m.roll), float(m.pitch), float(m.yaw),
                       float(m.rollspeed), float(m.pitchspeed), float(m.yawspeed)), out)

    # -- the reorder buffer ---------------------------------------------------------------------
    def _open_buffer(self) -> None:
        """A message older than the newest of its own kind arrived (jitter): from now on every
        telemetry message goes through the buffer. Its own kinds only: the kinds of one frame
        need not share a stamp (PX4 stamps each stream on its own)."""
        if self._max_window_ms > 0 and not self._window_ms:
            self._window_ms = self._max_window_ms
            p = self._pending
            self.t_newest_ms = max(self.t_latest_ms, self._pos_t_ms, self._act_t_ms,
                                   p.t_ms if p is not None else -1)

    def _hold(self, t: Any, handler: Callable[..., None], args: tuple[Any, ...], out: PollResult) -> None:
        """Put one message in the reorder buffer; release, in stamp order, what is
        ``reorder_window_ms`` older than the newest stamp. A stamp that is not a finite number
        goes straight to its handler (which drops and counts it)."""
        if not _isfinite(t):
            self._release(handler, args, out)
            return
        held = self._held
        newest = self.t_newest_ms
        if newest >= 0 and newest - t > self._reboot_backstep_ms:
            # a new timeline (reboot): what is held belongs to the old one; the handler declares it
            self.flush_held(out)
            newest = -1
        if t > newest:
            self.t_newest_ms = newest = t
        elif t < newest:
            self.stats.reordered += 1
        self._held_seq += 1
        heapq.heappush(held, (t, self._held_seq, handler, args))
        release_to = newest - self._window_ms
        while held and held[0][0] <= release_to:
            _, _, h, a = heapq.heappop(held)
            self._release(h, a, out)

    def _release(self, handler: Callable[..., None], args: tuple[Any, ...], out: PollResult) -> None:
        self._releasing = True
        try:
            handler(*args, out)
        finally:
            self._releasing = False

    def flush_held(self, out: PollResult) -> None:
        """Release every held message in stamp order (without emitting the pending frame)."""
        held = self._held
        while held:
            _, _, handler, args = heapq.heappop(held)
            self._release(handler, args, out)
        if self._window_ms:
            self.t_newest_ms = -1

    # -- values in wire order (the link's own decode) ------------------------------------------
    # Each first hands its message to the reorder buffer while it is open (one attribute read
    # while it is not: these run per message).
    def position(self, v: tuple[Any, ...], out: PollResult) -> None:
        """LOCAL_POSITION_NED in wire order (time_boot_ms, x, y, z, vx, vy, vz), floats."""
        if self._window_ms and not self._releasing:
            self._hold(v[0], self.position, (v,), out)
            return
        if not all(map(_isfinite, v)):
            self.stats.non_finite += 1
            return
        t = v[0]
        if not self._accept_part(t, self._pos_t_ms):
            return
        self._streams.note(MSG_LOCAL_POSITION_NED, t)
        self._pos_t_ms = t
        self._pos = frames.ned_to_nwu((v[1], v[2], v[3]))
        self._vel = frames.ned_to_nwu((v[4], v[5], v[6]))
        p = self._pending
        if p is not None and t >= p.t_ms and self._act_t_ms >= p.t_ms:
            self._emit(p, out, exact=True)  # complete (module docstring)

    def servo_raw(self, time_usec: int, port: int, raw: Sequence[int], out: PollResult) -> None:
        """SERVO_OUTPUT_RAW's stamp (uint32 µs, unwrapped here), port and servo1..8."""
        if self._window_ms and not self._releasing:
            self._hold(self._unwrap_usec32_to_ms(time_usec), self.servo_raw, (time_usec, port, raw), out)
            return
        if self.have_actuator_status:
            return  # ACTUATOR_OUTPUT_STATUS carries the same outputs as floats: prefer it
        if port != 0:
            return  # servo 9-16 bank: not motors on the frames we support
        t = self._unwrap_usec32_to_ms(time_usec)
        self._set_actuator(t, [float(v) for v in raw[: self._n_rotors]], MSG_SERVO_OUTPUT_RAW, out)

    def actuator_status(self, time_usec: int, vals: Sequence[float], out: PollResult) -> None:
        """The motors' outputs (the first n_rotors of ACTUATOR_OUTPUT_STATUS.actuator), floats."""
        if self._window_ms and not self._releasing:
            self._hold(time_usec // US_PER_MS, self.actuator_status, (time_usec, vals), out)
            return
        if not self.have_actuator_status:
            # Switching source: a SERVO_OUTPUT_RAW of the same stamp is not a duplicate of this.
            self.have_actuator_status = True
            self._act_t_ms = -1
        if not all(map(_isfinite, vals)):
            self.stats.non_finite += 1
            return
        self._set_actuator(time_usec // US_PER_MS, vals, MSG_ACTUATOR_OUTPUT_STATUS, out)

    def attitude(self, vals: tuple[Any, ...], out: PollResult) -> None:
        """ATTITUDE in wire order (time_boot_ms, roll, pitch, yaw, three rates), floats."""
        if self._window_ms and not self._releasing:
            self._hold(vals[0], self.attitude, (vals,), out)
            return
        if not all(map(_isfinite, vals)):
            self.stats.non_finite += 1
            return
        t = vals[0]
        newest = self._pending.t_ms if self._pending is not None else self._last_sample_ms
        if self._last_sample_ms >= 0 and newest - t > self._reboot_backstep_ms:
            self.stats.reboots += 1
            self._events.append(LinkEvent("reboot", t, {"from_ms": newest}))
            self.reset()
            newest = -1
        if t == newest:
            self.stats.duplicate += 1
            return
        if t < newest:
            self.stats.out_of_order += 1
            self._open_buffer()
            return
        self._streams.note(MSG_ATTITUDE, t)
        if t > self.t_latest_ms:  # max() without the call (per message)
            self.t_latest_ms = t
        if self._pending is not None:
            self._emit(self._pending, out, exact=False)
        euler = frames.euler_mavlink_to_model(vals[1], vals[2], vals[3])
        rates = frames.frd_to_flu((vals[4], vals[5], vals[6]))
        self._pending = p = _Attitude(t, euler, rates)
        # The same completeness test ends position and _set_actuator (inline: it runs per message).
        if self._pos_t_ms >= t and self._act_t_ms >= t:
            self._emit(p, out, exact=True)

    # -- internals ---------------------------------------------------------------------------
    def _set_actuator(self, t: int, pwm_us: Sequence[float], mid: int, out: PollResult) -> None:
        if not self._accept_part(t, self._act_t_ms):
            return
        f = self.actuator_filter
        if f is not None:
            pwm_us = f(pwm_us, self.armed)
        omega_sq = self.omega.convert(pwm_us)
        if omega_sq is None:
            self.stats.invalid_field += 1  # no ESC command: garbage, never clamped into thrust
            return
        self._streams.note(mid, t)
        self._act_t_ms = t
        self._omega_sq = omega_sq
        p = self._pending
        if p is not None and t >= p.t_ms and self._pos_t_ms >= p.t_ms:
            self._emit(p, out, exact=True)  # complete (module docstring)

    def _accept_part(self, t: int, last_t: int) -> bool:
        """Position/actuator parts: duplicates and out-of-order parts are dropped and counted."""
        if t == last_t:
            self.stats.duplicate += 1
            return False
        if t < last_t:
            if last_t - t > self._reboot_backstep_ms:
                return True  # the ATTITUDE path declares the reboot; accept the new timeline
            self.stats.out_of_order += 1
            self._open_buffer()
            return False
        if t <= self._last_sample_ms and self._pending is None:
            self.stats.late += 1  # its frame has been emitted with held data; still the newest part
        return True

    def _emit(self, p: _Attitude, out: PollResult, exact: bool) -> None:
        self._pending = None
        t = p.t_ms
        if (self._pos_t_ms < 0 or self._act_t_ms < 0
                or abs(t - self._pos_t_ms) > self._max_hold_ms
                or abs(t - self._act_t_ms) > self._max_hold_ms):
            self.stats.incomplete += 1
            return
        if not self.connected:
            self.stats.while_lost += 1
            return
        last = self._last_sample_ms
        if last >= 0:
            dt = t - last
            nominal = self._period_ms
            if nominal > 0.0 and dt > self._gap_factor * nominal:
                self.stats.gaps += 1
                self.stats.gap_ms_total += dt
                self._events.append(LinkEvent("gap", t, {"gap_ms": dt, "expected_ms": round(nominal, 2)}))
            else:
                # the nominal period follows the normal spacing (gaps excluded)
                self._period_ms = float(dt) if nominal <= 0.0 else nominal + PERIOD_SMOOTHING * (dt - nominal)
        self._last_sample_ms = t
        if t > self.t_latest_ms:
            self.t_latest_ms = t
        omega_sq = self._omega_sq
        self.sample(t, p.euler, p.rates, omega_sq, self._mixer.forward(omega_sq), self._esc_speeds(t), out)

    @property
    def steady(self) -> bool:
        """Whether a whole frame in one datagram would only be accepted and emitted, with no rule of
        the plugin's between (what :mod:`companion.link.steady` takes): connected, nothing pending
        or held, the actuators from ACTUATOR_OUTPUT_STATUS, no actuator filter, no contact judged
        here."""
        return (self.connected and self._pending is None and not self._window_ms and self.have_actuator_status
                and self.actuator_filter is None and not self.judge_contact)

    def sample(self, t: int, euler: frames.Vec3, rates: frames.Vec3, omega_sq: tuple[float, ...],
               u: tuple[float, float, float, float], esc_rad_s: tuple[float, ...] | None,
               out: PollResult) -> None:
        """The sample of the frame at ``t`` (its position and velocity the ones held), with the
        link's armed and landed states (and its contact judgement where the plugin asked)."""
        self.stats.samples += 1
        ls = self.landed_state
        on_ground, landing = landed_flags(ls)
        if self.judge_contact:
            on_ground, self.flipped_on_ground = self.ground.update(
                t / MS_PER_S, self._pos, self._vel, euler, on_ground, ls == mavftc.MAV_LANDED_STATE_LANDING)
        out.samples.append(Sample(t, self._pos, self._vel, euler, rates, omega_sq, u, on_ground,
                                  self.armed, landing, esc_rad_s))

    def _unwrap_usec32_to_ms(self, time_usec: int) -> int:
        """SERVO_OUTPUT_RAW.time_usec is uint32: unwrap near the newest time."""
        ref_us = max(self.t_latest_ms, self._pending.t_ms if self._pending else 0) * US_PER_MS
        half = 1 << (USEC32_BITS - 1)
        wraps = (ref_us - time_usec + half) >> USEC32_BITS
        return (time_usec + (max(wraps, 0) << USEC32_BITS)) // US_PER_MS


__all__ = ["FrameAssembler", "LANDING_OR_LANDED", "PERIOD_SMOOTHING", "RAD_S_PER_RPM", "landed_flags"]
