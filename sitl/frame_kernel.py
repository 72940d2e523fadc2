"""A telemetry frame's hot messages packed in one compiled call, byte for byte as pymavlink packs them.

Owns: :func:`pack_frame` (ESC_STATUS, ATTITUDE, LOCAL_POSITION_NED, SERVO_OUTPUT_RAW,
ACTUATOR_OUTPUT_STATUS, GLOBAL_POSITION_INT and FTC_SIM_TRUTH of one frame, from the
simulator's measurement, rotor vectors and truth, as unsigned MAVLink 2 packets with
consecutive sequence numbers: the fields as :class:`sitl.telemetry.TelemetryBuilder` computes
them, each message's payload struct as its generated class declares it, trailing zero bytes
cut, the header, CRC-16/MCRF4XX with the message's CRC_EXTRA), the layout tables it packs by
(built once from the dialect's classes), the layout of its two argument vectors (``IO_*``,
``IN_*``) and :class:`FramePacker` (those vectors, filled from the simulator's public members).
Must not touch: what a field means (the telemetry builder's functions are the reference, and
``tests/unit/test_sitl_endpoint_frame.py`` holds this to their bytes), signing (a signed link
packs in Python), sockets, the link's sequence number (the caller advances it).

Why: the same messages built and packed in Python cost ~25 µs a frame hot and several
times that in a process woken from ``select`` with its caches emptied by other processes: most
of what the SITL's loop costs at real time (docs/performance.md).

A value pymavlink's pack would refuse (an integer outside its field, a float too large for
float32, a non-finite value rounded to an integer) makes the call return :data:`REFUSED`; the
caller then builds those messages in Python, which raises as it always did.
"""

from __future__ import annotations

import copy
import math
import re
import struct
from typing import Any

import numpy as np

from companion.mavlink.dialect import mavftc
from companion.mavlink.framer import STX_V2
from companion.model.jit import fast_callable, jit
from companion.model.vehicle import LINEAR_EXPO
from sitl.commands import EARTH_RADIUS_M, Home
from sitl.telemetry import (
    ACTUATOR_CHANNELS,
    ESC_CHANNELS,
    INT16_MAX,
    INT16_MIN,
    RPM_PER_RAD_S,
    SERVO_CHANNELS,
    TRUTH_ROTORS,
)
from sitl.units import CDEG_PER_DEG, CM_PER_M, DEGE7_PER_DEG, MM_PER_M, US_PER_MS

C = mavftc

#: the messages :func:`pack_frame` packs, in the order of their index (``FM_*``)
FRAME_MESSAGES: tuple[Any, ...] = (C.MAVLink_esc_status_message, C.MAVLink_attitude_message,
                                   C.MAVLink_local_position_ned_message, C.MAVLink_servo_output_raw_message,
                                   C.MAVLink_actuator_output_status_message,
                                   C.MAVLink_global_position_int_message, C.MAVLink_ftc_sim_truth_message)
(FM_ESC, FM_ATTITUDE, FM_LOCAL_POSITION, FM_SERVO, FM_ACTUATOR, FM_GLOBAL_POSITION,
 FM_TRUTH) = range(len(FRAME_MESSAGES))
#: the message id of each FM_* index
FRAME_IDS = tuple(int(cls.id) for cls in FRAME_MESSAGES)
#: message id → its index in FRAME_MESSAGES
FRAME_INDEX = {int(cls.id): i for i, cls in enumerate(FRAME_MESSAGES)}

# -- wire types (a struct format character each) ---------------------------------------------
T_U8, T_I8, T_U16, T_I16, T_U32, T_I32, T_U64, T_I64, T_F32, T_F64 = range(10)
_STRUCT_TYPES = {"B": T_U8, "b": T_I8, "H": T_U16, "h": T_I16, "I": T_U32, "i": T_I32, "Q": T_U64,
                 "q": T_I64, "f": T_F32, "d": T_F64}
#: bytes per wire type
_SIZES = np.array([1, 1, 2, 2, 4, 4, 8, 8, 4, 8], dtype=np.int64)
#: the smallest and largest value of each integer wire type (T_U64 is bounded by int64 here:
#: every value packed is an int64)
_INT_LO = np.array([0, -(2**7), 0, -(2**15), 0, -(2**31), 0, -(2**63), 0, 0], dtype=np.int64)
_INT_HI = np.array([2**8 - 1, 2**7 - 1, 2**16 - 1, 2**15 - 1, 2**32 - 1, 2**31 - 1, 2**63 - 1, 2**63 - 1,
                    0, 0], dtype=np.int64)
#: the header before the payload: STX, len, incompat, compat, seq, sysid, compid, msgid (3)
HEADER_BYTES = 10
CRC_BYTES = 2
CRC_SEED = 0xFFFF
#: the bit that makes a float64 NaN quiet
QUIET_NAN_BIT = np.uint64(1 << 51)


def _layout(cls: Any) -> np.ndarray:
    """Per wire scalar of ``cls`` (arrays flattened): its wire type and its index in the
    constructor's order with arrays flattened."""
    fmt = cls.unpacker.format
    fmt = fmt.decode() if isinstance(fmt, bytes) else fmt
    chars = [c for n, t in re.findall(r"(\d*)([a-zA-Z])", fmt.lstrip("<")) for c in t * int(n or 1)]
    decl = list(cls.fieldnames)
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    flat_start, k = {}, 0
    for name in decl:
        flat_start[name] = k
        k += max(1, lengths[name])
    src = [flat_start[name] + i for name in cls.ordered_fieldnames
           for i in range(max(1, lengths[name]))]
    return np.array([[_STRUCT_TYPES[c], s] for c, s in zip(chars, src, strict=True)], dtype=np.int64)


_LAYOUTS = [_layout(cls) for cls in FRAME_MESSAGES]
#: the most wire scalars of any frame message
MAX_SCALARS = max(rows.shape[0] for rows in _LAYOUTS)
#: per message: (wire type, declaration index) of each wire scalar, padded with -1
LAYOUT = np.full((len(FRAME_MESSAGES), MAX_SCALARS, 2), -1, dtype=np.int64)
#: per message: message id, CRC_EXTRA, wire scalars
META = np.zeros((len(FRAME_MESSAGES), 3), dtype=np.int64)
for _i, _rows in enumerate(_LAYOUTS):
    LAYOUT[_i, :_rows.shape[0]] = _rows
    META[_i] = (FRAME_MESSAGES[_i].id, FRAME_MESSAGES[_i].crc_extra, _rows.shape[0])
#: the longest packet of a frame message
MAX_PACKET_BYTES = HEADER_BYTES + CRC_BYTES + max(int(cls.unpacker.size) for cls in FRAME_MESSAGES)

#: the lowest 32 bits (SERVO_OUTPUT_RAW's time_usec)
U32_MASK = 0xFFFFFFFF
#: math.degrees' factor (CPython's radToDeg)
DEG_PER_RAD = 180.0 / math.pi
#: GLOBAL_POSITION_INT's heading: degrees modulo a turn, in centidegrees modulo a turn
TURN_DEG = 360.0
TURN_CDEG = int(TURN_DEG * CDEG_PER_DEG)

# -- the int64 vector ``io``: what changes per link (count, sequence, ids, the messages' indices),
# -- then per frame (stamp) and per vehicle (rotors), then the packets' ends out ----------------
IO_N, IO_SEQ, IO_SYSID, IO_COMPID = range(4)
#: from here: the frame-message index of each message to pack (IO_N of them), in the order sent
IO_IDS = 4
IO_STAMP_US = IO_IDS + len(FRAME_MESSAGES)
IO_ROTORS = IO_STAMP_US + 1
#: the bytes a combined call packed (sitl.serve_kernel.advance_frame): REFUSED, NOT_PACKED or > 0
IO_BYTES = IO_ROTORS + 1
#: from here: the end offset in ``out`` of each packet written
IO_ENDS = IO_BYTES + 1
N_IO = IO_ENDS + len(FRAME_MESSAGES)
#: bytes of a float64 / int64 (the vectors are written through struct, numpy's own conversion of
#: a tuple costs more than the kernel)
WORD_BYTES = 8

# -- the float64 vector ``inp``: the profile's PWM mapping, then the frame's sample ---------------
(IN_W2_MAX,      # ω² at full thrust [rad²/s²]
 IN_PWM_LOW,     # PWM of zero thrust [µs]
 IN_PWM_HIGH,    # PWM of full thrust [µs]
 IN_EXPO,        # thrust expo
 IN_EXPO_A,      # (1 - expo)², as Python computes it
 IN_HOME_LAT,    # home [deg], [deg], [m AMSL]
 IN_HOME_LON,
 IN_HOME_ALT,
 IN_EARTH_R,     # the earth's radius [m] (sitl.commands.Home.to_global)
 IN_EAST_R,      # the radius of home's circle of latitude [m], as Home.to_global computes it
 ) = range(10)
IN_Y = 10                     # 12: the measurement (x y z vx vy vz phi theta psi p q r, model frame)
IN_CMD = IN_Y + 12            # n: each rotor's commanded ω² [rad²/s²]; then n: its effective ω²


def in_truth(n_rotors: int) -> int:
    """Where FTC_SIM_TRUTH's sample starts in ``inp``: the true state (12, model frame), the
    U offset (4), each rotor's ω² offset and effectiveness (n each), crashed (1: 1.0)."""
    return IN_CMD + 2 * n_rotors


#: the truth sample: the true state first, then the U offset, then the rotors' vectors
TRUTH_U = 12
TRUTH_ROTOR_VECTORS = TRUTH_U + 4


def n_inp(n_rotors: int) -> int:
    """The length of ``inp`` for ``n_rotors`` rotors."""
    return in_truth(n_rotors) + TRUTH_ROTOR_VECTORS + 2 * n_rotors + 1


#: pack_frame's answer when a value cannot be packed as pymavlink would
REFUSED = -1
#: io[IO_BYTES] of a combined call that did not pack (its ticks stopped early or raised an event)
NOT_PACKED = -2


@jit(exact=True, inline=True)
def _quiet(x: float, bits: np.ndarray) -> float:
    """A NaN as x86 arithmetic passes it on in CPython: its sign and payload, quieted. (LLVM
    leaves the sign and payload of a NaN that arithmetic returns unspecified, so compiled code
    passes NaNs on by their bits only.)"""
    f = bits.view(np.float64)
    f[0] = x
    bits[0] |= QUIET_NAN_BIT
    return f[0]


@jit(exact=True, inline=True)
def _wrap_pi(a: float, bad: np.ndarray, bits: np.ndarray) -> float:
    """companion.model.frames.wrap_pi; an infinite angle (math.fmod refuses it) marks ``bad``."""
    if math.isinf(a):
        bad[0] = 1
    if math.isnan(a):
        return _quiet(a, bits)
    a = np.fmod(a + math.pi, 2.0 * math.pi)
    if a <= 0.0:
        a += 2.0 * math.pi
    return a - math.pi


@jit(exact=True, inline=True)
def _neg(x: float) -> float:
    """Python's ``-x``: the sign bit flipped, also of a NaN (compiled, ``-x`` may keep a NaN's sign)."""
    return math.copysign(x, -math.copysign(1.0, x))


@jit(exact=True, inline=True)
def _pwm_us(inp: np.ndarray, w2: float, bits: np.ndarray) -> float:
    """VehicleProfile.omega_sq_to_pwm (a NaN comes out as the NaN that went in, quieted)."""
    if math.isnan(w2):
        return _quiet(w2, bits)
    fraction = w2 / inp[IN_W2_MAX]
    f = 0.0 if fraction < 0.0 else 1.0 if fraction > 1.0 else fraction
    e = inp[IN_EXPO]
    if abs(e) < LINEAR_EXPO:
        c = f
    else:
        c = (-(1.0 - e) + math.sqrt(inp[IN_EXPO_A] + 4.0 * e * f)) / (2.0 * e)
    return inp[IN_PWM_LOW] + c * (inp[IN_PWM_HIGH] - inp[IN_PWM_LOW])


@jit(exact=True, inline=True)
def _rounded(x: float, bad: np.ndarray) -> int:
    """Python's ``round(x)`` (half to even); a value it refuses (NaN, ±inf) marks ``bad``."""
    if not math.isfinite(x) or abs(x) >= 2.0**62:
        bad[0] = 1
        return 0
    return int(np.rint(x))


@jit(exact=True, inline=True)
def _i16(x: float, bad: np.ndarray) -> int:
    """sitl.telemetry._i16: Python's round, clamped to int16 (what round refuses marks ``bad``)."""
    if not math.isfinite(x):
        bad[0] = 1
        return 0
    if x >= INT16_MAX:
        return INT16_MAX
    if x <= INT16_MIN:
        return INT16_MIN
    return max(INT16_MIN, min(INT16_MAX, int(np.rint(x))))


@jit(exact=True, inline=True)
def _py_mod(x: float, m: float) -> float:
    """Python's float ``x % m`` for m > 0 (the sign of the divisor; a zero is +0.0)."""
    r = np.fmod(x, m)
    if r != 0.0:
        if r < 0.0:
            r += m
    else:
        r = 0.0
    return r


@jit(exact=True, inline=True)
def _fill(m: int, inp: np.ndarray, n: int, stamp_us: int, iv: np.ndarray, fv: np.ndarray,
          bad: np.ndarray, bits: np.ndarray) -> None:
    """Message ``m``'s fields in its constructor's order (arrays flattened) into ``iv`` (integer
    fields) and ``fv`` (float fields): sitl.telemetry.TelemetryBuilder's ``*_args``."""
    y = IN_Y
    time_boot_ms = stamp_us // US_PER_MS
    if m == FM_ATTITUDE:
        iv[0] = time_boot_ms
        fv[1] = inp[y + 6]
        fv[2] = _neg(inp[y + 7])
        fv[3] = _wrap_pi(_neg(_wrap_pi(inp[y + 8], bad, bits)), bad, bits)
        fv[4] = inp[y + 9]
        fv[5] = _neg(inp[y + 10])
        fv[6] = _neg(inp[y + 11])
    elif m == FM_LOCAL_POSITION:
        iv[0] = time_boot_ms
        fv[1] = inp[y]
        fv[2] = _neg(inp[y + 1])
        fv[3] = _neg(inp[y + 2])
        fv[4] = inp[y + 3]
        fv[5] = _neg(inp[y + 4])
        fv[6] = _neg(inp[y + 5])
    elif m == FM_SERVO:
        iv[0] = stamp_us & U32_MASK
        iv[1] = 0
        k = min(n, SERVO_CHANNELS)
        for i in range(SERVO_CHANNELS):
            iv[2 + i] = _rounded(_pwm_us(inp, inp[IN_CMD + i], bits), bad) if i < k else 0
    elif m == FM_ACTUATOR:
        k = min(n, ACTUATOR_CHANNELS)
        iv[0] = stamp_us
        iv[1] = (1 << k) - 1
        for i in range(ACTUATOR_CHANNELS):
            fv[2 + i] = _pwm_us(inp, inp[IN_CMD + i], bits) if i < k else 0.0
    elif m == FM_GLOBAL_POSITION:
        north, east, down = inp[y], _neg(inp[y + 1]), _neg(inp[y + 2])
        lat = inp[IN_HOME_LAT] + (north / inp[IN_EARTH_R]) * DEG_PER_RAD
        lon = inp[IN_HOME_LON] + (east / inp[IN_EAST_R]) * DEG_PER_RAD
        yaw = _wrap_pi(_neg(_wrap_pi(inp[y + 8], bad, bits)), bad, bits)
        hdg = _py_mod(yaw * DEG_PER_RAD, TURN_DEG)
        iv[0] = time_boot_ms
        iv[1] = _rounded(lat * DEGE7_PER_DEG, bad)
        iv[2] = _rounded(lon * DEGE7_PER_DEG, bad)
        iv[3] = _rounded((inp[IN_HOME_ALT] - down) * MM_PER_M, bad)
        iv[4] = _rounded(_neg(down) * MM_PER_M, bad)
        iv[5] = _i16(inp[y + 3] * CM_PER_M, bad)
        iv[6] = _i16(_neg(inp[y + 4]) * CM_PER_M, bad)
        iv[7] = _i16(_neg(inp[y + 5]) * CM_PER_M, bad)
        iv[8] = _rounded(hdg * CDEG_PER_DEG, bad) % TURN_CDEG
    elif m == FM_TRUTH:
        t = IN_CMD + 2 * n
        u = t + TRUTH_U
        off = t + TRUTH_ROTOR_VECTORS
        eff = off + n
        k = min(n, TRUTH_ROTORS)
        iv[0] = stamp_us
        iv[1] = time_boot_ms
        for i in range(4):
            fv[2 + i] = inp[u + i]
        iv[6] = n
        for i in range(TRUTH_ROTORS):
            fv[7 + i] = inp[off + i] if i < k else 0.0
            fv[7 + TRUTH_ROTORS + i] = inp[eff + i] if i < k else 0.0
        p = 7 + 2 * TRUTH_ROTORS
        fv[p] = inp[t]
        fv[p + 1] = _neg(inp[t + 1])
        fv[p + 2] = _neg(inp[t + 2])
        fv[p + 3] = inp[t + 3]
        fv[p + 4] = _neg(inp[t + 4])
        fv[p + 5] = _neg(inp[t + 5])
        fv[p + 6] = inp[t + 6]
        fv[p + 7] = _neg(inp[t + 7])
        fv[p + 8] = _wrap_pi(_neg(_wrap_pi(inp[t + 8], bad, bits)), bad, bits)
        iv[p + 9] = 1 if inp[eff + n] != 0.0 else 0
    else:  # FM_ESC
        k = min(n, ESC_CHANNELS)
        iv[0] = 0
        iv[1] = stamp_us
        for i in range(ESC_CHANNELS):
            rpm = 0
            if i < k:
                w2 = inp[IN_CMD + n + i]
                if w2 < 0.0:
                    bad[0] = 1  # math.sqrt refuses it
                else:
                    rpm = _rounded(math.sqrt(w2) * RPM_PER_RAD_S, bad)
            iv[2 + i] = rpm
            fv[2 + ESC_CHANNELS + i] = 0.0
            fv[2 + 2 * ESC_CHANNELS + i] = 0.0


@jit(exact=True, aot="i8(u1[::1], i8[::1], f8[::1])")
def pack_frame(out: np.ndarray, io: np.ndarray, inp: np.ndarray) -> int:
    """Pack the frame messages ``io[IO_IDS:IO_IDS + io[IO_N]]`` (FM_* indices) into ``out`` from
    the sample in ``inp``, with sequence numbers from ``io[IO_SEQ]`` on; each packet's end offset
    into ``io[IO_ENDS:]``. Returns the bytes written, or REFUSED (nothing valid written)."""
    n_msgs = io[IO_N]
    seq = io[IO_SEQ]
    sysid = io[IO_SYSID]
    compid = io[IO_COMPID]
    stamp_us = io[IO_STAMP_US]
    n = io[IO_ROTORS]
    iv = np.zeros(MAX_SCALARS, dtype=np.int64)
    fv = np.zeros(MAX_SCALARS)
    f32 = np.zeros(1, dtype=np.float32)
    f32_bits = f32.view(np.uint32)
    f64 = np.zeros(1)
    f64_bits = f64.view(np.uint64)
    bad = np.zeros(1, dtype=np.int64)
    o = 0
    for j in range(n_msgs):
        m = io[IO_IDS + j]
        _fill(m, inp, n, stamp_us, iv, fv, bad, f64_bits)
        if bad[0] != 0:
            return REFUSED
        p0 = o + HEADER_BYTES
        p = p0
        for s in range(META[m, 2]):
            t = LAYOUT[m, s, 0]
            k = LAYOUT[m, s, 1]
            if t == T_F32:
                x = fv[k]
                f32[0] = x
                if math.isinf(f32[0]) and not math.isinf(x):
                    return REFUSED  # struct.pack('f') overflows
                v = np.uint64(f32_bits[0])
                size = 4
            elif t == T_F64:
                f64[0] = fv[k]
                v = f64_bits[0]
                size = 8
            else:
                i = iv[k]
                if i < _INT_LO[t] or i > _INT_HI[t]:
                    return REFUSED
                v = np.uint64(i)
                size = _SIZES[t]
            for b in range(size):
                out[p + b] = (v >> np.uint64(8 * b)) & np.uint64(0xFF)
            p += size
        # MAVLink 2: trailing zero bytes of the payload are not sent, its first byte always is
        while p > p0 + 1 and out[p - 1] == 0:
            p -= 1
        msg_id = META[m, 0]
        out[o] = STX_V2
        out[o + 1] = p - p0
        out[o + 2] = 0
        out[o + 3] = 0
        out[o + 4] = seq
        out[o + 5] = sysid
        out[o + 6] = compid
        out[o + 7] = msg_id & 0xFF
        out[o + 8] = (msg_id >> 8) & 0xFF
        out[o + 9] = (msg_id >> 16) & 0xFF
        crc = CRC_SEED
        for q in range(o + 1, p):
            crc = _crc_byte(crc, out[q])
        crc = _crc_byte(crc, META[m, 1])
        out[p] = crc & 0xFF
        out[p + 1] = crc >> 8
        o = p + CRC_BYTES
        io[IO_ENDS + j] = o
        seq = (seq + 1) & 0xFF
    return o


@jit(exact=True, inline=True)
def _crc_byte(crc: int, byte: int) -> int:
    """One byte into CRC-16/MCRF4XX (MAVLink's X.25 checksum)."""
    tmp = (byte ^ crc) & 0xFF
    tmp = (tmp ^ (tmp << 4)) & 0xFF
    return ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF


def load_kernel() -> None:
    """Compile :func:`pack_frame` (or load it from numba's cache) with the argument types the
    endpoint passes: one ATTITUDE of a four-rotor vehicle."""
    n = 4
    io = np.zeros(N_IO, dtype=np.int64)
    io[IO_N] = 1
    io[IO_ROTORS] = n
    io[IO_IDS] = FM_ATTITUDE
    inp = np.zeros(n_inp(n))
    inp[IN_W2_MAX] = 1.0
    pack_frame(np.zeros(MAX_PACKET_BYTES * len(FRAME_MESSAGES), dtype=np.uint8), io, inp)


class FramePacker:
    """One vehicle's frame messages through :func:`pack_frame`: the kernel's vectors, filled
    from the simulator's public members once per frame (:meth:`sample`), packed per link
    (:meth:`pack`: each link has its own sequence numbers and ids)."""

    def __init__(self, sim: Any, home: Home) -> None:
        n = int(sim.n_rotors)
        self.n_rotors = n
        self.out = np.zeros(MAX_PACKET_BYTES * len(FRAME_MESSAGES), dtype=np.uint8)
        self.io = np.zeros(N_IO, dtype=np.int64)
        self.io[IO_ROTORS] = n
        #: the kernel as a hot call site binds it (the arrays here are exactly its declared types);
        #: without the ahead-of-time module, numba compiles it here, before any frame
        self._pack = fast_callable(pack_frame)
        self.inp = inp = np.zeros(n_inp(n))
        self._truth = in_truth(n)
        self._sample_struct = struct.Struct(f"={self._truth - IN_Y}d")
        self._truth_struct = struct.Struct(f"={n_inp(n) - self._truth}d")
        #: io's head for k messages: IO_N .. IO_COMPID, then the k indices
        self._head_structs = [struct.Struct(f"={IO_IDS + k}q") for k in range(len(FRAME_MESSAGES) + 1)]
        #: the two vectors' bytes, which the structs write into
        self._inp_bytes = self.inp.data.cast("B")
        self._io_bytes = self.io.data.cast("B")
        #: io's items as Python ints (numpy's own item access costs several times more, cold)
        self._io_words = self.io.data
        self._out_bytes = self.out.data
        #: the vectors a combined call takes after the compiled ticks' arguments
        self.vectors = (self.out, self.io, self.inp)
        #: the run (FM_* indices, the list given) io's head holds for a combined call; None: not set
        self.head_run: list[int] | None = None
        #: whether the frame's FTC_SIM_TRUTH sample has been taken (sample_truth)
        self.truth_sampled = False
        prof = sim.profile
        pwm = prof.pwm
        inp[IN_W2_MAX] = prof.omega_sq_max_rad2_s2
        inp[IN_PWM_LOW] = pwm.pwm_low_us
        inp[IN_PWM_HIGH] = pwm.pwm_high_us
        inp[IN_EXPO] = pwm.thrust_expo
        inp[IN_EXPO_A] = (1.0 - pwm.thrust_expo) ** 2
        inp[IN_HOME_LAT] = home.lat_deg
        inp[IN_HOME_LON] = home.lon_deg
        inp[IN_HOME_ALT] = home.alt_m
        inp[IN_EARTH_R] = EARTH_RADIUS_M
        inp[IN_EAST_R] = EARTH_RADIUS_M * math.cos(math.radians(home.lat_deg))

    def __deepcopy__(self, memo: dict[int, Any]) -> FramePacker:
        # a copied endpoint gets vectors of its own (their memoryviews do not copy), the same kernel
        twin = copy.copy(self)
        twin.out, twin.io, twin.inp = self.out.copy(), self.io.copy(), self.inp.copy()
        twin._inp_bytes = twin.inp.data.cast("B")
        twin._io_bytes = twin.io.data.cast("B")
        twin._io_words = twin.io.data
        twin._out_bytes = twin.out.data
        twin.vectors = (twin.out, twin.io, twin.inp)
        return twin

    def sample(self, sim: Any, stamp_us: int) -> None:
        """The frame at ``stamp_us``: the measurement and the rotors' ω² the messages are made of
        (FTC_SIM_TRUTH's sample is taken by :meth:`sample_truth`, in frames that send it)."""
        self._sample_struct.pack_into(self._inp_bytes, IN_Y * WORD_BYTES, *sim.measurement_vector,
                                      *sim.rotor_cmd_omega_sq, *sim.rotor_omega_sq_effective)
        self.io[IO_STAMP_US] = stamp_us
        self.truth_sampled = False

    def sample_truth(self, sim: Any) -> None:
        """FTC_SIM_TRUTH's sample of the frame (:meth:`sample`): the true state and the fault truth."""
        tr = sim.truth()
        self._truth_struct.pack_into(self._inp_bytes, self._truth * WORD_BYTES, *sim.state_vector,
                                     *tr.u_offset, *tr.rotor_omega_sq_offset, *tr.rotor_effectiveness,
                                     1.0 if sim.crashed else 0.0)
        self.truth_sampled = True

    def pack(self, indices: list[int], seq: int, sysid: int, compid: int) -> bytes | None:
        """The packets of the frame messages ``indices`` (FM_*) of the sampled frame, sequence
        numbers from ``seq`` on (one after another); None: a value pymavlink would refuse.
        :meth:`ends` gives where each packet ends."""
        k = len(indices)
        self._head_structs[k].pack_into(self._io_bytes, 0, k, seq, sysid, compid, *indices)
        self.head_run = None
        n_bytes = self._pack(self.out, self.io, self.inp)
        if n_bytes == REFUSED:
            return None
        return self.out[:n_bytes].tobytes()

    def set_run(self, indices: list[int], sysid: int, compid: int) -> None:
        """The head of the frames a combined call (sitl.serve_kernel.advance_frame) samples and
        packs itself, which sets their sequence number and stamp: the FM_* ``indices`` and the
        ids (:meth:`pack` writes a head of its own)."""
        k = len(indices)
        self._head_structs[k].pack_into(self._io_bytes, 0, k, 0, sysid, compid, *indices)
        self.head_run = indices

    def packed_bytes(self) -> int:
        """What the last combined call packed: the bytes (> 0), REFUSED or NOT_PACKED."""
        n_bytes: int = self._io_words[IO_BYTES]
        return n_bytes

    def unpack(self) -> None:
        """Mark the packets of the last combined call gone (a period that made none of its own)."""
        self._io_words[IO_BYTES] = NOT_PACKED

    def packed(self) -> memoryview | None:
        """The packets the last combined call packed (a view of ``out``, valid until the next
        call); None: it packed nothing (REFUSED or NOT_PACKED)."""
        n_bytes: int = self._io_words[IO_BYTES]
        return self._out_bytes[:n_bytes] if n_bytes > 0 else None

    def ends(self, k: int) -> list[int]:
        """The end offsets of the ``k`` packets of the last :meth:`pack`."""
        return [int(e) for e in self.io[IO_ENDS:IO_ENDS + k]]


__all__ = [
    "FM_TRUTH", "FRAME_IDS", "FRAME_INDEX", "FRAME_MESSAGES", "IO_BYTES", "IO_COMPID", "IO_ENDS", "IO_IDS",
    "IO_N",
    "IO_ROTORS", "IO_SEQ", "IO_STAMP_US", "IO_SYSID", "MAX_PACKET_BYTES", "NOT_PACKED", "N_IO", "REFUSED",
    "FramePacker",
    "load_kernel", "n_inp", "pack_frame",
]
