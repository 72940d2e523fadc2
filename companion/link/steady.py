"""The steady telemetry datagram in one compiled call: framing, checks, decoding and the frame's
assembly into one sample's values.

Owns: :func:`steady_datagram`, the kernel that takes a UDP datagram holding one whole telemetry
frame of the autopilot (the project's SITL sends one per control period: ESC_STATUS, ATTITUDE,
LOCAL_POSITION_NED, SERVO_OUTPUT_RAW, ACTUATOR_OUTPUT_STATUS and messages nothing uses, all with
one stamp) and returns the sample's values and the assembler's new state, byte for byte what the
general path (:class:`~companion.link.transport.DatagramSplitter` and
:class:`~companion.link.assembly.FrameAssembler`) makes of it, and the datagram's tlog records;
:class:`SteadyPath`, which packs the assembler's state for it and writes the result back. Must not
touch: sockets, the link's state machine, anything not in such a frame.

It takes a datagram only when the general path would do nothing but decode, accept and emit:
every packet MAVLink 2, unsigned and whole, each hot one's CRC and length good and from the
autopilot's ids, exactly one ATTITUDE, LOCAL_POSITION_NED and ACTUATOR_OUTPUT_STATUS (any
ESC_STATUS) that make exactly one sample, every value finite, every stamp newer than its kind's
last, the ω² valid, no gap, nothing held. Anything else (a HEARTBEAT, a COMMAND_ACK, MAVLink 1,
a duplicate, a reboot, a gap, a bad CRC …) returns 0 before anything changed, and the datagram
takes the general path, which judges and counts it as always (the kernel has no state of its
own: what it returns is written back only when it took the datagram).
tests/unit/test_link_steady.py feeds the same datagrams to both paths.
"""

from __future__ import annotations

import math
import struct
from typing import Any, Protocol

import numpy as np

from companion.adapters.base import AutopilotIdentity
from companion.link.assembly import PERIOD_SMOOTHING, RAD_S_PER_RPM, FrameAssembler, landed_flags
from companion.link.records import US_PER_MS, LinkStats
from companion.link.streams import StreamMonitor
from companion.link.transport import (
    MSG_ACTUATOR_OUTPUT_STATUS,
    MSG_ATTITUDE,
    MSG_LOCAL_POSITION_NED,
    MSG_SERVO_OUTPUT_RAW,
    USED_MESSAGES,
)
from companion.mavlink.dialect import mavftc
from companion.mavlink.framer import CHECKSUM_LEN, CRC_SEED, MIN_V2_PACKET_LEN, STX_V2, V2_HEADER_LEN
from companion.model.jit import JIT_ACTIVE, fast_callable, jit
from companion.samples import Sample

#: A message's kind in the kernel's table (by message id)
K_OTHER = 0  # the general path's (decoded by pymavlink, or not in the dialect)
K_SKIP = 1  # in the dialect, used by nothing: counted as not decoded
K_ATT = 2
K_LPN = 3
K_AOS = 4
K_ESC = 5
K_SERVO = 6  # skipped while ACTUATOR_OUTPUT_STATUS is the actuators' source (the only case here)
_HOT_KINDS = {MSG_ATTITUDE: K_ATT, MSG_LOCAL_POSITION_NED: K_LPN, MSG_ACTUATOR_OUTPUT_STATUS: K_AOS,
              mavftc.MAVLINK_MSG_ID_ESC_STATUS: K_ESC}
_HOT_CLASSES: dict[int, Any] = {
    K_ATT: mavftc.MAVLink_attitude_message, K_LPN: mavftc.MAVLink_local_position_ned_message,
    K_AOS: mavftc.MAVLink_actuator_output_status_message, K_ESC: mavftc.MAVLink_esc_status_message}
#: Wire layouts the kernel reads (MAVLink 2 orders fields by size: each starts aligned)
_LAYOUTS = {K_ATT: "<Iffffff", K_LPN: "<Iffffff", K_ESC: "<Q4i4f4fB"}
_AOS_HEAD = "<QI"
#: Header offsets (framer's layout: STX len incompat compat seq sysid compid msgid)
_H_LEN, _H_INCOMPAT, _H_SYSID, _H_COMPID, _H_MSGID = 1, 2, 5, 6, 7
#: ESC_STATUS's rotors per message, and where its fields sit in the payload
_ESC_PER_MSG = 4
_ESC_RPM_AT, _ESC_INDEX_AT = 8, 56
#: ACTUATOR_OUTPUT_STATUS's outputs start here in its payload
_AOS_ACT_AT = 12
#: The largest payload the kernel decodes (its scratch buffer)
SCRATCH_BYTES = 256
#: A tlog record's stamp [bytes] (big-endian µs)
_STAMP_BYTES = 8
_BYTE_BITS = 8
_BYTE_MASK = 0xFF
#: µs per ms as the stamps' own unsigned type (a mixed signed/unsigned division is a float one)
_US_PER_MS_U64 = np.uint64(US_PER_MS)
_CRC_MASK = 0xFFFF
#: A NamedTuple built from all its fields without its generated ``__new__`` (one Python call less
#: per sample; the same object)
_new_tuple = tuple.__new__
#: the datagram's bytes as the kernel's array: the dtype given as an object, positionally (numpy
#: parses neither a keyword nor a type then: half the call's cost)
_frombuffer = np.frombuffer
_U1 = np.dtype(np.uint8)

# ``pa``: what is fixed between calls (rebuilt when the ids, the PWM map or the scale change)
P_SYSID, P_COMPID, P_N, P_MAX_HOLD_MS, P_GAP_FACTOR = 0, 1, 2, 3, 4
P_PWM_LO, P_INV_SPAN, P_W2_MAX, P_EXPO, P_PWM_TOP = 5, 6, 7, 8, 9
#: the payload sizes of ATTITUDE, LOCAL_POSITION_NED, ACTUATOR_OUTPUT_STATUS, ESC_STATUS (kind order)
P_SIZE_ATT = 10
#: then the mixer's matrix, 4 rows of n
P_MIXER = 14
# ``st``: the assembler's state between datagrams, the kernel's own while the path holds it
# (written back only when the datagram is taken)
S_LAST, S_POS_T, S_ACT_T, S_LATEST, S_PERIOD = 0, 1, 2, 3, 4
#: then the ESCs' speeds (n) and their stamps (n)
S_ESC = 5
# ``out``: the sample in :class:`~companion.samples.Sample`'s order, then what the link counts
O_T, O_POS, O_VEL, O_EULER, O_RATES = 0, 1, 4, 7, 10
O_LATEST, O_MSGS_IN, O_NOT_DECODED, O_TLOG_BYTES, O_ESC_OK = 13, 14, 15, 16, 17
O_U = 18
#: then ω² (n), the ESCs' speeds (n) and their stamps (n)
O_OMEGA = 22


def st_size(n: int) -> int:
    return S_ESC + 2 * n


def out_size(n: int) -> int:
    return O_OMEGA + 3 * n


@jit(exact=True)
def _wrap_pi(a: float) -> float:
    """:func:`companion.model.frames.wrap_pi`, the same operations (numba has numpy's fmod, not
    math's; a remainder is exact, so both give the same bits)."""
    a = np.fmod(a + math.pi, 2.0 * math.pi)
    if a <= 0.0:
        a += 2.0 * math.pi
    return a - math.pi


@jit(exact=True)
def _finite(v: Any, start: int, count: int) -> bool:
    """``v[start:start + count]`` all finite (the general path's check of every value)."""
    for k in range(start, start + count):
        if not math.isfinite(v[k]):
            return False
    return True


@jit(exact=True)
def _ned_to_nwu(v: Any, start: int, out: Any, at: int) -> None:
    """:func:`companion.model.frames.ned_to_nwu` (and ``frd_to_flu``, the same map) of
    ``v[start:start + 3]`` into ``out[at:at + 3]``."""
    out[at] = float(v[start])
    out[at + 1] = -float(v[start + 1])
    out[at + 2] = -float(v[start + 2])


@jit(exact=True)
def _crc_ok(data: Any, start: int, end: int, extra: int) -> bool:
    """The packet ``data[start:end]``'s CRC-16/MCRF4XX over its header, payload and CRC_EXTRA."""
    crc = CRC_SEED
    crc_at = end - CHECKSUM_LEN
    for k in range(start + 1, crc_at + 1):
        b = data[k] if k < crc_at else extra
        tmp = (b ^ (crc & _BYTE_MASK)) & _BYTE_MASK
        tmp = (tmp ^ (tmp << 4)) & _BYTE_MASK
        crc = ((crc >> _BYTE_BITS) ^ (tmp << _BYTE_BITS) ^ (tmp << 3) ^ (tmp >> 4)) & _CRC_MASK
    return crc == (data[crc_at] | (data[crc_at + 1] << _BYTE_BITS))


@jit(exact=True, aot="i8(u1[::1], i8, u1[::1], u1[::1], f8[::1], f8[::1], f8[::1], u1[::1], u1[::1])")
def steady_datagram(data: Any, stamp: int, kinds: Any, crc_extra: Any, pa: Any, st: Any, out: Any,
                    scratch: Any, tlog: Any) -> int:
    """1, the sample in ``out`` and the new state in ``st`` when the datagram is a steady frame
    (module docstring), its tlog records (``stamp`` µs before each packet) in ``tlog``; else 0,
    ``st`` as it was and nothing in ``out`` to use."""
    n = int(pa[P_N])
    max_hold = pa[P_MAX_HOLD_MS]
    last, pos_t, act_t, latest, period = st[S_LAST], st[S_POS_T], st[S_ACT_T], st[S_LATEST], st[S_PERIOD]
    for j in range(2 * n):
        out[O_OMEGA + n + j] = st[S_ESC + j]
    esc_w, esc_t = O_OMEGA + n, O_OMEGA + 2 * n
    f32, u32 = scratch.view(np.float32), scratch.view(np.uint32)
    i32, u64 = scratch.view(np.int32), scratch.view(np.uint64)
    size, n_tlog = len(data), 0
    pend_t = -1.0  # the ATTITUDE's stamp while its frame is pending (-1: none)
    att = lpn = aos = emitted = False
    msgs_in = not_decoded = 0
    i = 0
    while i < size:
        if data[i] != STX_V2 or i + 2 >= size or data[i + _H_INCOMPAT] != 0:
            return 0
        plen = data[i + _H_LEN]
        end = i + MIN_V2_PACKET_LEN + plen
        if end > size or n_tlog + _STAMP_BYTES + end - i > len(tlog):
            return 0
        for b in range(_STAMP_BYTES):
            tlog[n_tlog + b] = (stamp >> (_BYTE_BITS * (_STAMP_BYTES - 1 - b))) & _BYTE_MASK
        n_tlog += _STAMP_BYTES
        for k in range(i, end):
            tlog[n_tlog + k - i] = data[k]
        n_tlog += end - i
        mid = data[i + _H_MSGID] | (data[i + _H_MSGID + 1] << 8) | (data[i + _H_MSGID + 2] << 16)
        kind = kinds[mid] if mid < len(kinds) else K_OTHER
        if kind == K_OTHER:
            return 0
        if kind == K_SKIP or kind == K_SERVO:
            not_decoded += 1
            i = end
            continue
        if emitted or plen > pa[P_SIZE_ATT + kind - K_ATT] or not _crc_ok(data, i, end, crc_extra[mid]):
            return 0
        if data[i + _H_SYSID] != pa[P_SYSID] or data[i + _H_COMPID] != pa[P_COMPID]:
            return 0
        for k in range(int(pa[P_SIZE_ATT + kind - K_ATT])):  # the payload, truncated zeros restored
            scratch[k] = data[i + V2_HEADER_LEN + k] if k < plen else 0
        msgs_in += 1
        i = end
        if kind == K_ESC:
            t = float(u64[0] // _US_PER_MS_U64)
            first = int(scratch[_ESC_INDEX_AT])
            for k in range(_ESC_PER_MSG):
                r = first + k
                if r < n:
                    out[esc_w + r] = abs(float(i32[_ESC_RPM_AT // 4 + k])) * RAD_S_PER_RPM
                    out[esc_t + r] = t
            continue
        if kind == K_ATT or kind == K_LPN:  # one layout: time_boot_ms, six floats
            if att if kind == K_ATT else lpn:
                return 0  # a second one: the general path's
            t = float(u32[0])
            if not _finite(f32, 1, 6):
                return 0
        if kind == K_ATT:
            att = True
            if t <= last:  # a duplicate, out of order or a reboot (nothing pending: the caller's rule)
                return 0
            if t > latest:
                latest = t
            out[O_T] = t
            out[O_EULER] = float(f32[1])
            out[O_EULER + 1] = -float(f32[2])
            out[O_EULER + 2] = _wrap_pi(-float(f32[3]))
            _ned_to_nwu(f32, 4, out, O_RATES)
            pend_t = t
        elif kind == K_LPN:
            lpn = True
            if t <= pos_t or (t <= last and pend_t < 0.0):
                return 0  # a duplicate, out of order, a new timeline or late: the general path's
            pos_t = t
            _ned_to_nwu(f32, 1, out, O_POS)
            _ned_to_nwu(f32, 4, out, O_VEL)
        else:  # K_AOS
            if aos:
                return 0
            aos = True
            t = float(u64[0] // _US_PER_MS_U64)
            base = _AOS_ACT_AT // 4
            if not _finite(f32, base, n):
                return 0
            if t <= act_t or (t <= last and pend_t < 0.0):
                return 0
            lo, inv_span, w2_max = pa[P_PWM_LO], pa[P_INV_SPAN], pa[P_W2_MAX]
            expo, top = pa[P_EXPO], pa[P_PWM_TOP]
            for k in range(n):
                v = float(f32[base + k])
                if not 0.0 <= v <= top:
                    return 0
                c = (v - lo) * inv_span
                c = 0.0 if c < 0.0 else 1.0 if c > 1.0 else c
                out[O_OMEGA + k] = w2_max * ((1.0 - expo) * c + expo * c * c)
            act_t = t
        # the frame is complete once both parts are at least as new as its attitude (a part
        # from an earlier datagram completing it: the general path's, which holds that part)
        if pend_t >= 0.0 and pos_t >= pend_t and act_t >= pend_t:
            if not (lpn and aos):
                return 0
            t = pend_t
            if abs(t - pos_t) > max_hold or abs(t - act_t) > max_hold:
                return 0
            if last >= 0.0:
                dt = t - last
                if period > 0.0 and dt > pa[P_GAP_FACTOR] * period:
                    return 0
                period = dt if period <= 0.0 else period + PERIOD_SMOOTHING * (dt - period)
            last = t
            if t > latest:
                latest = t
            for row in range(4):
                acc = 0.0
                for k in range(n):
                    acc += pa[P_MIXER + row * n + k] * out[O_OMEGA + k]
                out[O_U + row] = acc
            oldest = out[esc_t]
            for k in range(1, n):
                if out[esc_t + k] < oldest:
                    oldest = out[esc_t + k]
            out[O_ESC_OK] = 0.0 if oldest < 0.0 or t - oldest > max_hold or oldest > t else 1.0
            emitted = True
    if not emitted:
        return 0
    st[S_LAST], st[S_POS_T], st[S_ACT_T], st[S_LATEST], st[S_PERIOD] = last, pos_t, act_t, latest, period
    for j in range(2 * n):
        st[S_ESC + j] = out[esc_w + j]
    out[O_LATEST], out[O_MSGS_IN] = latest, msgs_in
    out[O_NOT_DECODED], out[O_TLOG_BYTES] = not_decoded, n_tlog
    return 1


def _kind_tables() -> tuple[np.ndarray, np.ndarray]:
    """The kernel's tables by message id: each id's kind, and its CRC_EXTRA."""
    top = max(mavftc.mavlink_map) + 1
    kinds = np.zeros(top, dtype=np.uint8)
    extra = np.zeros(top, dtype=np.uint8)
    for mid, cls in mavftc.mavlink_map.items():
        extra[mid] = cls.crc_extra
        kinds[mid] = K_SKIP if mid not in USED_MESSAGES else _HOT_KINDS.get(mid, K_OTHER)
    kinds[MSG_SERVO_OUTPUT_RAW] = K_SERVO
    return kinds, extra


def _check_layouts() -> None:
    """The kernel reads the dialect's wire layouts at fixed offsets: refuse any other."""
    for kind, fmt in _LAYOUTS.items():
        if _HOT_CLASSES[kind].unpacker.format not in (fmt, fmt.encode()):
            raise ValueError(f"unexpected wire layout of {_HOT_CLASSES[kind].msgname}")
    aos = str(mavftc.MAVLink_actuator_output_status_message.unpacker.format)
    if not aos.startswith(_AOS_HEAD) or struct.calcsize(_AOS_HEAD) != _AOS_ACT_AT:
        raise ValueError("unexpected wire layout of ACTUATOR_OUTPUT_STATUS")


class RecordLog(Protocol):
    """Where the steady path's tlog records go (:class:`companion.outputs.TlogWriter`)."""

    def stamp_us(self, wall_time_s: float) -> int: ...

    def write_block(self, records: Any, count: int) -> None: ...


class SteadyPath:
    """The link's use of :func:`steady_datagram`: when the assembler is in the state the kernel
    takes (nothing pending or held, connected, the actuators from ACTUATOR_OUTPUT_STATUS, no
    actuator filter, no contact judged here), hand it the datagram, and on success emit the
    sample as the general path would have.

    The assembler's state between datagrams lives in the kernel's vector while the path holds it
    (:meth:`take` lends it once, not per datagram); the link calls :meth:`hand_back` before
    anything else of the assembler's runs, which writes it back as the general path would have
    left it. Only ``t_latest_ms`` (read on every poll) is kept current in the assembler."""

    def __init__(self, asm: FrameAssembler, n_rotors: int, stats: LinkStats, streams: StreamMonitor) -> None:
        _check_layouts()
        self._asm, self._n, self._stats, self._streams = asm, n_rotors, stats, streams
        self._kernel = fast_callable(steady_datagram)
        self._kinds, self._crc_extra = _kind_tables()
        self._pa = np.zeros(P_MIXER + 4 * n_rotors)
        self._pa_ap: AutopilotIdentity | None = None
        self._pa_version = -1
        self._st: Any = np.zeros(st_size(n_rotors))
        self._pack_st = struct.Struct(f"={st_size(n_rotors)}d").pack_into
        self._out = np.zeros(out_size(n_rotors))
        self._scratch = np.zeros(SCRATCH_BYTES, dtype=np.uint8)
        self._tlog = np.zeros(1 << 16, dtype=np.uint8)
        #: the state is in ``_st`` (the assembler's copy is stale but for t_latest_ms)
        self._holding = False
        #: the last sample taken (its position, velocity and ω² are the assembler's held parts)
        self._last: Sample | None = None
        # where the sample's parts end in the kernel's output
        self._omega_end = O_OMEGA + n_rotors
        self._esc_end = O_OMEGA + 2 * n_rotors

    def _params(self, ap: AutopilotIdentity) -> Any:
        """The kernel's fixed values for ``ap`` and the PWM map in force (rebuilt when either changes)."""
        asm = self._asm
        omega = asm.omega
        if ap is not self._pa_ap or omega.version != self._pa_version:
            pa = self._pa
            n = self._n
            pa[P_SYSID], pa[P_COMPID], pa[P_N] = ap.system_id, ap.component_id, n
            pa[P_MAX_HOLD_MS], pa[P_GAP_FACTOR] = asm._max_hold_ms, asm._gap_factor
            pa[P_PWM_LO], pa[P_INV_SPAN], pa[P_W2_MAX], pa[P_EXPO], pa[P_PWM_TOP] = omega.constants
            for kind, cls in _HOT_CLASSES.items():
                pa[P_SIZE_ATT + kind - K_ATT] = cls.unpacker.size
            pa[P_MIXER:P_MIXER + 4 * n] = np.array(asm._mixer.matrix, dtype=np.float64).reshape(-1)
            self._pa_ap, self._pa_version = ap, omega.version
        return self._pa

    def _lend(self) -> None:
        """The assembler's state into the kernel's vector."""
        asm = self._asm
        self._pack_st(self._st, 0, asm._last_sample_ms, asm._pos_t_ms, asm._act_t_ms, asm.t_latest_ms,
                      asm._period_ms, *asm._esc_rad_s, *asm._esc_t_ms)
        self._holding = True

    def hand_back(self) -> None:
        """Write the state held in the kernel's vector back to the assembler (before the general
        path, or anyone else, reads it); nothing when the assembler has it."""
        if not self._holding:
            return
        self._holding = False
        asm, n = self._asm, self._n
        st = self._st.tolist()
        asm._last_sample_ms, asm._pos_t_ms = int(st[S_LAST]), int(st[S_POS_T])
        asm._act_t_ms, asm.t_latest_ms, asm._period_ms = int(st[S_ACT_T]), int(st[S_LATEST]), st[S_PERIOD]
        asm._esc_rad_s[:] = st[S_ESC:S_ESC + n]
        asm._esc_t_ms[:] = map(int, st[S_ESC + n:S_ESC + 2 * n])
        s = self._last
        if s is not None:
            asm._pos, asm._vel, asm._omega_sq = s.position_m, s.velocity_m_s, s.omega_sq_cmd_rad2_s2
            self._last = None

    def take(self, data: bytes, ap: AutopilotIdentity, wall_s: float, tlog: RecordLog | None,
             out: Any) -> int:
        """How many messages of the datagram (from ``ap``) were handed over when it was taken (its
        sample in ``out``, its records stamped ``wall_s`` to ``tlog``); 0: nothing changed, the
        general path's turn."""
        if not self._holding:
            self._lend()
        res = self._out
        stamp_us = tlog.stamp_us(wall_s) if tlog is not None else 0
        if not self._kernel(_frombuffer(data, _U1), stamp_us, self._kinds, self._crc_extra,
                            self._params(ap), self._st, res, self._scratch, self._tlog):
            return 0
        o = res.tolist()
        (t, x, y, z, vx, vy, vz, e0, e1, e2, r0, r1, r2, latest, handed, not_decoded, n_tlog, esc_ok,
         u0, u1, u2, u3) = o[:O_OMEGA]
        t = int(t)
        handed, not_decoded = int(handed), int(not_decoded)
        asm, stats = self._asm, self._stats
        stats.messages_in += handed
        stats.not_decoded += not_decoded
        stats.samples += 1
        if tlog is not None:
            tlog.write_block(self._tlog[:int(n_tlog)], handed + not_decoded)
        self._streams.note_frame(t)
        asm.t_latest_ms = int(latest)
        on_ground, landing = landed_flags(asm.landed_state)
        self._last = s = _new_tuple(Sample, (
            t, (x, y, z), (vx, vy, vz), (e0, e1, e2), (r0, r1, r2), tuple(o[O_OMEGA:self._omega_end]),
            (u0, u1, u2, u3), on_ground, asm.armed, landing,
            tuple(o[self._omega_end:self._esc_end]) if esc_ok else None))
        out.samples.append(s)
        return handed


def steady_path(asm: FrameAssembler, n_rotors: int, stats: LinkStats,
                streams: StreamMonitor) -> SteadyPath | None:
    """A :class:`SteadyPath` where the kernel is compiled (None without numba: the general path
    does everything)."""
    if not JIT_ACTIVE:
        return None
    return SteadyPath(asm, n_rotors, stats, streams)


__all__ = ["RecordLog", "SteadyPath", "steady_datagram", "steady_path"]
