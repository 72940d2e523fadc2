"""A MAVLink fuzzer for a running SITL or companion over UDP, with a liveness report.

Owns: generating fuzz frames (:class:`FrameGenerator`: valid messages of the project's dialect
with random field values of each field's wire type and correct CRCs, and mutated frames), sending
them to a target (:func:`run`), and watching the target while it does (HEARTBEAT gaps, sim-time
pace from ``time_boot_ms``, a command round trip afterwards, RSS growth of a pid, a traceback in
a log file). Must not touch: the SITL or the companion themselves (they are only a UDP peer and a
pid here); the framer and the dialect are used, never changed.

Frames. Frame ``i`` of seed ``s`` is a pure function of ``(s, i)`` (its own ``random.Random``),
so a frame that upsets a target can be regenerated from its index alone. Kinds (:class:`Kind`):

- ``valid``: one message of the dialect (every message class can be drawn; those the two
  processes handle are drawn half of the time), MAVLink 2, trailing zeros truncated as a sender
  must, CRC with the message's CRC_EXTRA: it reaches the handlers. Field values of the right wire
  type: NaN, ±inf, ±max, the smallest normal and subnormal, small integers (enum-like), random
  bit patterns; integers at their extremes or random, enum fields often a value of their enum,
  ``target_system``/``target_component`` often the target's ids; ``char`` arrays random bytes
  (NUL-free, non-UTF-8, printable, empty). The source ids are often the autopilot's (1, 1).
- ``valid_v1``: the same as MAVLink 1 (message ids < 256).
- ``batch``: 2–8 valid frames in one datagram (as the SITL sends a telemetry frame).
- ``flipped``: a valid frame with 1–4 bytes XOR-ed with a non-zero byte (header, payload or CRC).
- ``truncated``: a proper prefix of a valid frame.
- ``extended``: a valid frame followed by 1–64 random bytes.
- ``wrong_length``: a valid frame whose length byte was changed (nothing else).
- ``overlong``: a valid message with 1–32 random bytes more payload than its message has, the
  length byte and the CRC made to match (a CRC-correct frame longer than the receiver knows).
- ``spliced``: the head of one valid frame and the tail of another.
- ``garbage``: 1–300 random bytes, a third of them starting with a MAVLink 2 start byte.

Liveness. While it sends, and for ``--after`` seconds afterwards, the fuzzer reads what the
target sends to its socket: HEARTBEATs (the largest gap between two, wall time), and the
``time_boot_ms`` of ATTITUDE and SYSTEM_TIME (sim time), whose progress over wall time is the
target's pace (a SITL at ``--speedup 5`` that keeps up shows 5.0). Every 0.5 s it asks for
SYSTEM_TIME at ``--clock-hz`` and for HEARTBEAT at its default interval, so that a fuzz
SET_MESSAGE_INTERVAL turning either off (the SITL takes one from any sender) hides the target's
liveness for at most that long; ``--clock-hz 0`` leaves the streams as the storm sets them.
Then it sends MAV_CMD_REQUEST_MESSAGE(AUTOPILOT_VERSION) a few times and times the COMMAND_ACK.
With ``--as-autopilot SYS:COMP`` it plays a companion's autopilot (a HEARTBEAT from those ids
every 0.5 s), so that the storm's frames from those ids reach the companion's telemetry path.

CLI::

    python -m tools.fuzz (--listen HOST:PORT | --connect HOST:PORT) [-n N] [--seed S] [--rate FPS]
                         [--pool N] [--only KINDS] [--as-autopilot SYS:COMP] [--pid PID]
                         [--stderr-log FILE] [--expect-speedup X] [--json FILE]

``--listen``: the target sends to us (the SITL's ``--out udpout:HOST:PORT``); its address is learnt
from its first datagram. ``--connect``: we send to the target (the companion's ``--master
udpin:HOST:PORT``), which answers to our ephemeral port.
"""

from __future__ import annotations

import argparse
import enum
import functools
import json
import math
import os
import random
import select
import socket
import struct
import sys
import time
from collections import Counter
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

from companion.mavlink import framer
from companion.mavlink.dialect import mavftc

C = mavftc
DEFAULT_FRAMES = 1_000_000
#: frames sent between two reads of the target's replies (unpaced storm)
READ_EVERY_FRAMES = 64
#: the fuzzer's socket buffers: the SITL streams ~700 messages/s at it while it is busy sending
SOCKET_BUFFER_BYTES = 4 << 20
MAX_DATAGRAM_BYTES = 65535
MAX_PAYLOAD_BYTES = 255
#: how long to wait for a --listen target's first datagram
FIRST_DATAGRAM_TIMEOUT_S = 15.0
#: the fuzzer's own ids on the wire for its measuring messages (a ground station's)
FUZZER_SYSID = 255
FUZZER_COMPID = 190
#: how often the fuzzer re-asks for the streams it measures with (and says where it is): a fuzz
#: SET_MESSAGE_INTERVAL can turn a stream off, and the gap it leaves is at most this long
RESTORE_PERIOD_S = 0.5
#: the wall window of the slowest-pace figure
PACE_WINDOW_S = 1.0
COMMAND_TRIES = 5
COMMAND_TIMEOUT_S = 1.0
#: bytes of each float kind's IEEE bit pattern
FLOAT32_BITS, FLOAT64_BITS = 32, 64


class FuzzError(RuntimeError):
    """The fuzzer cannot run as asked (bad address, no target, bad pid)."""


class Kind(enum.Enum):
    VALID = "valid"
    VALID_V1 = "valid_v1"
    BATCH = "batch"
    FLIPPED = "flipped"
    TRUNCATED = "truncated"
    EXTENDED = "extended"
    WRONG_LENGTH = "wrong_length"
    OVERLONG = "overlong"
    SPLICED = "spliced"
    GARBAGE = "garbage"


#: relative weights of the kinds in a storm
DEFAULT_MIX: Mapping[Kind, float] = {
    Kind.VALID: 0.45, Kind.VALID_V1: 0.05, Kind.BATCH: 0.05, Kind.FLIPPED: 0.10,
    Kind.TRUNCATED: 0.08, Kind.EXTENDED: 0.06, Kind.WRONG_LENGTH: 0.06, Kind.OVERLONG: 0.05,
    Kind.SPLICED: 0.05, Kind.GARBAGE: 0.05,
}

#: the shape of the mutations (see the module docstring)
GARBAGE_MAX_BYTES = 300
GARBAGE_STX_SHARE = 1 / 3
BATCH_MAX_FRAMES = 8
OVERLONG_MAX_EXTRA_BYTES = 32
FLIP_MAX_BYTES = 4
EXTEND_MAX_BYTES = 64
#: valid frames drawn from FOCUS_MESSAGES rather than the whole dialect
FOCUS_SHARE = 0.5
#: valid frames whose arrays end in zeros (exercises MAVLink 2's trailing-zero truncation)
ZERO_TAIL_SHARE = 0.2

#: messages one of the two processes decodes or acts on: drawn for half of the valid frames, so
#: that a storm reaches every handler many times (the other half is any message of the dialect)
FOCUS_MESSAGES = (
    "HEARTBEAT", "COMMAND_LONG", "COMMAND_INT", "COMMAND_ACK", "PARAM_SET", "PARAM_REQUEST_READ",
    "PARAM_REQUEST_LIST", "PARAM_VALUE", "SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT",
    "SET_MODE", "MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_REQUEST_LIST", "ATTITUDE",
    "LOCAL_POSITION_NED", "SERVO_OUTPUT_RAW", "ACTUATOR_OUTPUT_STATUS", "EXTENDED_SYS_STATE",
    "SYS_STATUS", "STATUSTEXT", "MESSAGE_INTERVAL", "AUTOPILOT_VERSION", "HOME_POSITION",
    "SYSTEM_TIME", "TIMESYNC", "RADIO_STATUS", "SETUP_SIGNING", "GLOBAL_POSITION_INT",
    "FTC_COMPENSATION", "FTC_STATUS", "FTC_SIM_TRUTH",
)

#: struct code and integer range per MAVLink wire type (floats have no range)
_WIRE: dict[str, tuple[str, int, int]] = {
    "uint8_t": ("B", 0, 0xFF), "int8_t": ("b", -0x80, 0x7F),
    "uint16_t": ("H", 0, 0xFFFF), "int16_t": ("h", -0x8000, 0x7FFF),
    "uint32_t": ("I", 0, 0xFFFFFFFF), "int32_t": ("i", -0x80000000, 0x7FFFFFFF),
    "uint64_t": ("Q", 0, 0xFFFFFFFFFFFFFFFF), "int64_t": ("q", -0x8000000000000000, 0x7FFFFFFFFFFFFFFF),
    "float": ("f", 0, 0), "double": ("d", 0, 0), "char": ("s", 0, 0),
}
_F32 = struct.Struct("<f")
_F64 = struct.Struct("<d")
_FLOAT_SPECIALS = (math.nan, math.inf, -math.inf, 0.0, -0.0, 1.0, -1.0)
_F32_EXTREMES = (3.4028234663852886e38, -3.4028234663852886e38, 1.1754943508222875e-38, 1.401298464324817e-45)
_F64_EXTREMES = (sys.float_info.max, -sys.float_info.max, sys.float_info.min, 5e-324)
#: small integers that enum-like float parameters take (message ids, modes, flags, booleans)
_SMALL_INT_RANGE = (-5, 600)
_V2_HEADER = struct.Struct("<BBBBBBBHB")
_V1_HEADER = struct.Struct("<BBBBBB")


@dataclass(frozen=True)
class _FieldPlan:
    name: str
    code: str  # struct code of one element
    count: int  # 1, or the array length (char arrays: the byte count, one bytes value)
    lo: int
    hi: int
    enum_values: tuple[int, ...]
    target: str | None  # "system" / "component" for target ids
    #: the whole field as raw bytes → values (random bit patterns for every element at once)
    raw: struct.Struct

    @property
    def bits(self) -> int:
        return 8 * self.raw.size // self.count


@dataclass(frozen=True)
class MessagePlan:
    """How to fill one message class's payload, in wire order."""

    cls: Any
    fields: tuple[_FieldPlan, ...]
    unpacker: struct.Struct

    @property
    def msg_id(self) -> int:
        return int(self.cls.id)


def message_plan(cls: Any) -> MessagePlan:
    """The wire-order field plan of a dialect message class (checked against its own struct)."""
    out = []
    fmt = "<"
    # pymavlink lists fieldtypes in declaration order and array_lengths in wire order
    for k, name in enumerate(cls.ordered_fieldnames):
        ftype, alen = cls.fieldtypes[cls.fieldnames.index(name)], cls.array_lengths[k]
        code, lo, hi = _WIRE[ftype]
        enum_name = cls.fieldenums_by_name.get(name)
        values: tuple[int, ...] = ()
        if enum_name and enum_name in C.enums:
            values = tuple(v for v in C.enums[enum_name] if lo <= v <= hi) if code not in "fds" else ()
        target = None
        if name in ("target_system", "target"):
            target = "system"
        elif name == "target_component":
            target = "component"
        if code == "s":
            fmt += f"{max(alen, 1)}s" if alen else "c"
            out.append(_FieldPlan(name, "c" if not alen else "s", max(alen, 1), 0, 0, (), None,
                                  struct.Struct(f"<{max(alen, 1)}s")))
        else:
            fmt += f"{alen}{code}" if alen else code
            out.append(_FieldPlan(name, code, max(alen, 1), lo, hi, values, target,
                                  struct.Struct(f"<{max(alen, 1)}{code}")))
    unpacker = struct.Struct(fmt)
    if unpacker.size != cls.unpacker.size or unpacker.format != cls.unpacker.format:
        raise FuzzError(f"{cls.msgname}: field plan {fmt} does not match the dialect's {cls.unpacker.format}")
    return MessagePlan(cls, tuple(out), unpacker)


@functools.cache
def dialect_plans() -> Mapping[int, MessagePlan]:
    """The plan of every message of the dialect, by message id (built once: ~200 classes)."""
    return MappingProxyType({mid: message_plan(cls) for mid, cls in sorted(C.mavlink_map.items())})


@dataclass(frozen=True)
class FuzzFrame:
    """One datagram of a storm. ``msg_id``/``values`` describe the valid message it claims
    (``valid``, ``valid_v1``) or was made from (the mutated kinds; None for ``garbage``);
    ``values`` are by field name, as the payload carries them (char arrays as bytes)."""

    index: int
    kind: Kind
    data: bytes
    msg_id: int | None = None
    values: Mapping[str, Any] | None = None
    #: the valid frame(s) a mutated frame was made from
    sources: tuple[bytes, ...] = ()
    sysid: int = 0
    compid: int = 0


class FrameGenerator:
    """Fuzz frames of the project's dialect, frame ``i`` a pure function of ``(seed, i)``."""

    def __init__(self, seed: int = 0, target_ids: tuple[int, int] = (1, 1),
                 mix: Mapping[Kind, float] | None = None) -> None:
        self.seed = int(seed)
        self.target_ids = target_ids
        mix = dict(DEFAULT_MIX if mix is None else mix)
        self.kinds = tuple(k for k, w in mix.items() if w > 0)
        if not self.kinds:
            raise FuzzError("the frame mix has no kind with a positive weight")
        self.weights = tuple(mix[k] for k in self.kinds)
        self.plans = dialect_plans()
        self._all = tuple(self.plans.values())
        self._focus = tuple(self.plans[getattr(C, f"MAVLINK_MSG_ID_{n}")] for n in FOCUS_MESSAGES
                            if hasattr(C, f"MAVLINK_MSG_ID_{n}"))
        self._v1 = tuple(p for p in self._all if p.msg_id < 256)

    def rng(self, index: int) -> random.Random:
        return random.Random((self.seed << 40) ^ index)

    def frame(self, index: int, kind: Kind | None = None) -> FuzzFrame:
        r = self.rng(index)
        if kind is None:
            kind = r.choices(self.kinds, self.weights)[0]
        if kind is Kind.GARBAGE:
            junk = bytearray(r.randbytes(r.randint(1, GARBAGE_MAX_BYTES)))
            if r.random() < GARBAGE_STX_SHARE:
                junk[0] = framer.STX_V2
            return FuzzFrame(index, kind, bytes(junk))
        if kind is Kind.VALID_V1:
            plan = r.choice(self._v1)
            data, values, sysid, compid = self._valid(r, plan, v1=True)
            return FuzzFrame(index, kind, data, plan.msg_id, values, (), sysid, compid)
        plan = self._pick(r)
        data, values, sysid, compid = self._valid(r, plan)
        if kind is Kind.VALID:
            return FuzzFrame(index, kind, data, plan.msg_id, values, (), sysid, compid)
        if kind is Kind.BATCH:
            more = r.randint(1, BATCH_MAX_FRAMES - 1)
            parts = [data] + [self._valid(r, self._pick(r))[0] for _ in range(more)]
            return FuzzFrame(index, kind, b"".join(parts), plan.msg_id, values, tuple(parts), sysid, compid)
        if kind is Kind.OVERLONG:
            extra = r.randbytes(r.randint(1, OVERLONG_MAX_EXTRA_BYTES))
            payload = data[framer.V2_HEADER_LEN:-framer.CHECKSUM_LEN]
            full = plan.unpacker.size
            payload = payload + bytes(full - len(payload)) + extra
            payload = payload[:MAX_PAYLOAD_BYTES]  # the length byte's limit
            longer = _v2_frame(plan.cls, payload, data[4], sysid, compid)
            return FuzzFrame(index, kind, longer, plan.msg_id, values, (data,), sysid, compid)
        out = bytearray(data)
        if kind is Kind.FLIPPED:
            for pos in r.sample(range(len(out)), min(len(out), r.randint(1, FLIP_MAX_BYTES))):
                out[pos] ^= r.randint(1, 255)
        elif kind is Kind.TRUNCATED:
            del out[r.randint(0, len(out) - 1):]
        elif kind is Kind.EXTENDED:
            out += r.randbytes(r.randint(1, EXTEND_MAX_BYTES))
        elif kind is Kind.WRONG_LENGTH:
            out[1] = (out[1] + r.randint(1, 255)) % 256
        elif kind is Kind.SPLICED:
            other = self._valid(r, self._pick(r))[0]
            out = out[:r.randint(1, len(out) - 1)] + other[r.randint(1, len(other) - 1):]
            return FuzzFrame(index, kind, bytes(out), plan.msg_id, values, (data, other), sysid, compid)
        else:
            raise FuzzError(f"unknown frame kind {kind}")
        return FuzzFrame(index, kind, bytes(out), plan.msg_id, values, (data,), sysid, compid)

    def frames(self, n: int, start: int = 0) -> Iterator[FuzzFrame]:
        for i in range(start, start + n):
            yield self.frame(i)

    # -- valid messages ------------------------------------------------------------------------
    def _pick(self, r: random.Random) -> MessagePlan:
        return r.choice(self._focus if r.random() < FOCUS_SHARE else self._all)

    def _ids(self, r: random.Random) -> tuple[int, int]:
        u = r.random()
        if u < 0.4:
            return self.target_ids
        if u < 0.6:
            return FUZZER_SYSID, FUZZER_COMPID
        if u < 0.7:
            return self.target_ids[0], C.MAV_COMP_ID_ONBOARD_COMPUTER
        return r.randint(0, 255), r.randint(0, 255)

    def _valid(self, r: random.Random, plan: MessagePlan, v1: bool = False
               ) -> tuple[bytes, dict[str, Any], int, int]:
        values: dict[str, Any] = {}
        flat: list[Any] = []
        zero_tail = r.random() < ZERO_TAIL_SHARE
        for f in plan.fields:
            if f.code in "sc":
                v = _char_value(r, f.count)
                values[f.name] = v
                flat.append(v)
                continue
            n = f.count
            if n > 1 and r.random() < 0.5:
                elems = list(f.raw.unpack(r.randbytes(f.raw.size)))
            else:
                elems = [self._number(r, f) for _ in range(n)]
            if f.code == "f":  # NaN payloads: what the receiver reads back from the wire
                elems = [_F32.unpack(_F32.pack(v))[0] for v in elems]
            if n > 1 and zero_tail:
                cut = r.randint(0, n)
                elems[cut:] = [0.0 if f.code in "fd" else 0] * (n - cut)
            values[f.name] = elems if n > 1 else elems[0]
            flat.extend(elems)
        payload = plan.unpacker.pack(*flat)
        sysid, compid = self._ids(r)
        seq = r.randint(0, 255)
        if v1:
            return _v1_frame(plan.cls, payload, seq, sysid, compid), values, sysid, compid
        n = len(payload)
        while n > 1 and payload[n - 1] == 0:
            n -= 1
        return _v2_frame(plan.cls, payload[:n], seq, sysid, compid), values, sysid, compid

    def _number(self, r: random.Random, f: _FieldPlan) -> float | int:
        if f.code == "f" or f.code == "d":
            return _float_value(r, f.code == "f")
        if f.target is not None:
            u = r.random()
            if u < 0.6:
                return self.target_ids[0] if f.target == "system" else self.target_ids[1]
            if u < 0.7:
                return 0
        u = r.random()
        if f.enum_values and u < 0.5:
            return r.choice(f.enum_values)
        if u < 0.75:
            return f.lo + r.getrandbits(f.bits)  # every MAVLink integer type spans 2**bits values
        return r.choice((f.lo, f.hi, 0, 1, min(f.hi, 2), max(f.lo, -1)))


def _float_value(r: random.Random, single: bool) -> float:
    u = r.random()
    if u < 0.2:
        v = r.choice(_FLOAT_SPECIALS)
    elif u < 0.3:
        v = r.choice(_F32_EXTREMES if single else _F64_EXTREMES)
    elif u < 0.55:
        v = float(r.randint(*_SMALL_INT_RANGE))
    elif u < 0.8:
        bits = r.getrandbits(FLOAT32_BITS if single else FLOAT64_BITS)
        v = (_F32 if single else _F64).unpack((bits).to_bytes(4 if single else 8, "little"))[0]
    else:
        v = r.uniform(-1e4, 1e4)
    return v


#: byte → a non-NUL byte, and byte → a printable ASCII byte (random bytes mapped, not drawn one by one)
_NO_NUL = bytes([1 + b % 255 for b in range(256)])
_PRINTABLE = bytes([0x20 + b % 0x5F for b in range(256)])


def _char_value(r: random.Random, n: int) -> bytes:
    u = r.random()
    if u < 0.3:
        return r.randbytes(n).translate(_NO_NUL)  # an unterminated string
    if u < 0.6:
        k = r.randint(0, n)
        return r.randbytes(k).translate(_PRINTABLE) + bytes(n - k)
    if u < 0.8:
        return r.randbytes(n)
    return bytes(n)


def _crc(cls: Any, body: bytes) -> bytes:
    return struct.pack("<H", C.mcrf4xx(body + bytes((cls.crc_extra,)), 0xFFFF))


def _v2_frame(cls: Any, payload: bytes, seq: int, sysid: int, compid: int) -> bytes:
    mid = int(cls.id)
    header = _V2_HEADER.pack(framer.STX_V2, len(payload), 0, 0, seq, sysid, compid, mid & 0xFFFF, mid >> 16)
    return header + payload + _crc(cls, header[1:] + payload)


def _v1_frame(cls: Any, payload: bytes, seq: int, sysid: int, compid: int) -> bytes:
    header = _V1_HEADER.pack(framer.STX_V1, len(payload), seq, sysid, compid, int(cls.id))
    return header + payload + _crc(cls, header[1:] + payload)


# -- watching the target ---------------------------------------------------------------------------

_TIME_FIELDS = {C.MAVLINK_MSG_ID_ATTITUDE: C.MAVLink_attitude_message,
                C.MAVLINK_MSG_ID_SYSTEM_TIME: C.MAVLink_system_time_message}


def _time_boot_ms_reader(cls: Any) -> Callable[[bytes], int]:
    """``time_boot_ms`` out of a (possibly truncated) payload of ``cls``."""
    u = cls.unpacker
    i = cls.ordered_fieldnames.index("time_boot_ms")

    def read(payload: bytes) -> int:
        if len(payload) < u.size:
            payload = payload + bytes(u.size - len(payload))
        return int(u.unpack_from(payload)[i])
    return read


_TIME_READERS = {mid: _time_boot_ms_reader(cls) for mid, cls in _TIME_FIELDS.items()}


class Phase(enum.Enum):
    BEFORE = "before"
    DURING = "during"
    AFTER = "after"


@dataclass
class PhaseStats:
    heartbeats: int = 0
    max_heartbeat_gap_s: float = 0.0
    datagrams: int = 0
    #: sim time over wall time from the first to the last stamp seen in the phase
    pace: float | None = None
    #: the slowest whole PACE_WINDOW_S of wall time in the phase (a stall shows here even when
    #: the target catches up later in the phase)
    min_window_pace: float | None = None
    sim_s: float = 0.0
    wall_s: float = 0.0


class Watcher:
    """What the target sends to the fuzzer's socket, per phase."""

    def __init__(self, watch_ids: tuple[int, int] | None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.watch_ids = watch_ids
        self.clock = clock
        self.phase = Phase.BEFORE
        self.phases = {p: PhaseStats() for p in Phase}
        self._last_hb: float | None = None
        self._stamps: dict[Phase, list[tuple[float, int]]] = {p: [] for p in Phase}
        self.acks: list[tuple[float, int, int]] = []  # (wall, command, result)
        self.bad_frames = 0
        self.max_heartbeat_gap_s = 0.0  # during and after the storm
        #: the storm's frame index as the sender last set it, and where the longest gap during or
        #: after the storm began (the first frame sent after the heartbeat before it)
        self.frame_index = -1
        self.max_gap_from_frame = -1
        self._index_at_last_hb = -1

    def enter(self, phase: Phase) -> None:
        self.phase = phase

    def feed(self, data: bytes) -> None:
        now = self.clock()
        st = self.phases[self.phase]
        st.datagrams += 1
        for p in framer.iter_packets(data):
            if not p.end - p.start >= framer.MIN_V2_PACKET_LEN or data[p.start] != framer.STX_V2:
                continue
            cls = C.mavlink_map.get(p.msg_id)
            if cls is None or (self.watch_ids is not None and (p.sysid, p.compid) != self.watch_ids):
                continue
            if p.msg_id not in (C.MAVLINK_MSG_ID_HEARTBEAT, C.MAVLINK_MSG_ID_COMMAND_ACK) \
                    and p.msg_id not in _TIME_READERS:
                continue
            if not framer.v2_crc_ok(data, p, cls.crc_extra, C.mcrf4xx):
                self.bad_frames += 1
                continue
            payload = data[p.start + framer.V2_HEADER_LEN:p.end - framer.CHECKSUM_LEN
                           - (framer.SIGNATURE_LEN if p.signed else 0)]
            if p.msg_id == C.MAVLINK_MSG_ID_HEARTBEAT:
                st.heartbeats += 1
                if self._last_hb is not None:
                    gap = now - self._last_hb
                    st.max_heartbeat_gap_s = max(st.max_heartbeat_gap_s, gap)
                    if gap > self.max_heartbeat_gap_s and self.phase is not Phase.BEFORE:
                        self.max_heartbeat_gap_s = gap
                        self.max_gap_from_frame = self._index_at_last_hb + 1
                self._last_hb = now
                self._index_at_last_hb = self.frame_index
            elif p.msg_id == C.MAVLINK_MSG_ID_COMMAND_ACK:
                u = cls.unpacker
                padded = payload + bytes(max(0, u.size - len(payload)))
                vals = dict(zip(cls.ordered_fieldnames, u.unpack_from(padded), strict=True))
                self.acks.append((now, int(vals["command"]), int(vals["result"])))
            else:
                self._stamps[self.phase].append((now, _TIME_READERS[p.msg_id](payload)))

    def silence_s(self) -> float:
        """Wall time since the last heartbeat (inf before the first)."""
        return math.inf if self._last_hb is None else self.clock() - self._last_hb

    def finish(self) -> None:
        """Fold the last heartbeat's silence in and compute each phase's pace."""
        if self._last_hb is not None:
            gap = self.silence_s()
            st = self.phases[self.phase]
            st.max_heartbeat_gap_s = max(st.max_heartbeat_gap_s, gap)
            if gap > self.max_heartbeat_gap_s and self.phase is not Phase.BEFORE:
                self.max_heartbeat_gap_s = gap
                self.max_gap_from_frame = self._index_at_last_hb + 1
        for phase, stamps in self._stamps.items():
            st = self.phases[phase]
            if len(stamps) < 2:
                continue
            # the newest stamp seen by each wall instant: a stream's rate change or reorder between
            # two messages must not count as sim time going backwards
            w0, s0 = stamps[0]
            best = max(s for _, s in stamps)
            w1 = max(w for w, s in stamps if s == best)
            st.wall_s = w1 - w0
            st.sim_s = (best - s0) / 1000.0
            st.pace = st.sim_s / st.wall_s if st.wall_s > 0 else None
            st.min_window_pace = _min_window_pace(stamps, PACE_WINDOW_S)


def _min_window_pace(stamps: Sequence[tuple[float, int]], window_s: float) -> float | None:
    """The least sim-time progress over consecutive wall windows of ``window_s`` (the newest
    stamp seen by each window's end), as a pace; None when the stamps span less than one window."""
    w0 = stamps[0][0]
    n_windows = int((stamps[-1][0] - w0) / window_s)
    if n_windows < 1:
        return None
    newest = [stamps[0][1]] * (n_windows + 1)  # newest stamp [ms] by the end of each window
    top = stamps[0][1]
    k = 0
    for w, s_ms in stamps:
        while k < n_windows and w > w0 + (k + 1) * window_s:
            k += 1
            newest[k] = top
        top = max(top, s_ms)
    while k < n_windows:
        k += 1
        newest[k] = top
    return min(newest[i + 1] - newest[i] for i in range(n_windows)) / 1000.0 / window_s


# -- the run -----------------------------------------------------------------------------------------

@dataclass(frozen=True)
class FuzzConfig:
    frames: int = DEFAULT_FRAMES
    seed: int = 0
    #: frames per second; 0 = as fast as the fuzzer can send
    rate_fps: float = 0.0
    target_ids: tuple[int, int] = (1, 1)
    #: whose HEARTBEATs/stamps are watched (None: anything the target sends)
    watch_ids: tuple[int, int] | None = None
    settle_s: float = 2.0
    after_s: float = 3.0
    clock_hz: float = 10.0
    command: bool = True
    mix: Mapping[Kind, float] | None = None
    #: impersonate the autopilot with these ids (its HEARTBEAT every RESTORE_PERIOD_S from the
    #: settle phase on): a companion then takes the storm's frames with these source ids as its
    #: autopilot's, instead of locking onto the first random id that sent a HEARTBEAT
    autopilot_ids: tuple[int, int] | None = None
    #: > 0: generate this many distinct frames and send them round-robin (frame i is frame
    #: i mod pool): a faster storm than generating every frame (~60 µs each), still reproducible
    pool: int = 0


@dataclass
class FuzzReport:
    frames_sent: int = 0
    frames_by_kind: dict[str, int] = field(default_factory=dict)
    bytes_sent: int = 0
    send_errors: int = 0
    storm_wall_s: float = 0.0
    frames_per_s: float = 0.0
    phases: dict[str, PhaseStats] = field(default_factory=dict)
    max_heartbeat_gap_s: float = 0.0
    #: the longest gap during or after the storm began after this many storm frames (0: it
    #: spans the storm's start)
    max_gap_from_frame: int = -1
    #: round-trip times of the command after the storm [s]; None for a try left unanswered
    command_rtts_s: list[float | None] = field(default_factory=list)
    rss_before_kb: int | None = None
    rss_after_kb: int | None = None
    pid_alive: bool | None = None
    traceback: bool | None = None
    log_excerpt: str = ""

    @property
    def rss_growth_kb(self) -> int | None:
        if self.rss_before_kb is None or self.rss_after_kb is None:
            return None
        return self.rss_after_kb - self.rss_before_kb

    @property
    def command_rtt_s(self) -> float | None:
        """The first answered try's round trip."""
        return next((t for t in self.command_rtts_s if t is not None), None)

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["rss_growth_kb"] = self.rss_growth_kb
        d["command_rtt_s"] = self.command_rtt_s
        return d

    def text(self, expect_speedup: float | None = None) -> str:
        lines = [f"frames sent {self.frames_sent} in {self.storm_wall_s:.1f} s "
                 f"({self.frames_per_s:.0f} frames/s, {self.bytes_sent} bytes, "
                 f"{self.send_errors} send errors)",
                 "  by kind: " + ", ".join(f"{k} {v}" for k, v in sorted(self.frames_by_kind.items()))]
        for name, st in self.phases.items():
            pace = "n/a" if st.pace is None else f"{st.pace:.2f}"
            if st.pace is not None and expect_speedup:
                pace += f" ({100.0 * st.pace / expect_speedup:.0f} % of x{expect_speedup:g})"
            slowest = ("" if st.min_window_pace is None
                       else f", slowest {PACE_WINDOW_S:g} s {st.min_window_pace:.2f}")
            lines.append(f"  {name:6s}: heartbeats {st.heartbeats}, max gap {st.max_heartbeat_gap_s:.2f} s, "
                         f"pace {pace} ({st.sim_s:.1f} sim s in {st.wall_s:.1f} wall s{slowest}), "
                         f"{st.datagrams} datagrams in")
        lines.append(f"max heartbeat gap {self.max_heartbeat_gap_s:.2f} s during and after the storm "
                     f"(the longest began after frame {self.max_gap_from_frame})")
        rtt = self.command_rtt_s
        lines.append("command after the storm: " + (
            "not sent" if not self.command_rtts_s else
            "unanswered" if rtt is None else f"answered in {rtt * 1e3:.1f} ms"))
        if self.rss_growth_kb is not None:
            lines.append(f"RSS {self.rss_before_kb} kB -> {self.rss_after_kb} kB "
                         f"({self.rss_growth_kb:+d} kB)")
        if self.pid_alive is not None:
            lines.append(f"target pid alive: {self.pid_alive}")
        if self.traceback is not None:
            lines.append(f"traceback in log: {self.traceback}")
        return "\n".join(lines)


def rss_kb(pid: int) -> int | None:
    """VmRSS of ``pid`` [kB], or None if it is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except (OSError, ValueError):
        return None
    return None


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    # a zombie (exited, not yet reaped by its parent) is not alive
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state != "Z"


class Target:
    """The fuzzer's socket and where the target is."""

    def __init__(self, *, listen: tuple[str, int] | None = None,
                 connect: tuple[str, int] | None = None) -> None:
        if (listen is None) == (connect is None):
            raise FuzzError("give exactly one of listen / connect")
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for opt in (socket.SO_RCVBUF, socket.SO_SNDBUF):
            self.sock.setsockopt(socket.SOL_SOCKET, opt, SOCKET_BUFFER_BYTES)
        try:
            self.sock.bind(listen if listen is not None else ("127.0.0.1", 0))
        except OSError as e:
            self.sock.close()
            raise FuzzError(f"cannot bind {listen}: {e}") from None
        self.sock.setblocking(False)
        self.address: tuple[str, int] | None = connect

    @property
    def port(self) -> int:
        return int(self.sock.getsockname()[1])

    def wait_first(self, watcher: Watcher, timeout_s: float = FIRST_DATAGRAM_TIMEOUT_S) -> None:
        """Learn a --listen target's address from its first datagram."""
        end = time.monotonic() + timeout_s
        while self.address is None:
            left = end - time.monotonic()
            if left <= 0:
                raise FuzzError(f"no datagram from the target on port {self.port} in {timeout_s:g} s")
            select.select([self.sock], [], [], left)
            self.drain(watcher)

    def drain(self, watcher: Watcher) -> int:
        n = 0
        while True:
            try:
                data, src = self.sock.recvfrom(MAX_DATAGRAM_BYTES)
            except (BlockingIOError, InterruptedError):
                return n
            except OSError:
                return n  # ICMP port unreachable surfacing: the target is not there (yet)
            if self.address is None:
                self.address = src
            watcher.feed(data)
            n += 1

    def send(self, data: bytes) -> bool:
        assert self.address is not None
        try:
            self.sock.sendto(data, self.address)
            return True
        except OSError:
            return False

    def close(self) -> None:
        self.sock.close()


class _Meter:
    """The fuzzer's own valid messages (the clock request, the command after the storm)."""

    def __init__(self, target_ids: tuple[int, int], autopilot_ids: tuple[int, int] | None = None) -> None:
        self.mav = C.MAVLink(None, FUZZER_SYSID, FUZZER_COMPID)
        self.target_ids = target_ids
        self.autopilot = None if autopilot_ids is None else C.MAVLink(None, *autopilot_ids)

    def command(self, cmd: int, *params: float, confirmation: int = 0) -> bytes:
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        msg = C.MAVLink_command_long_message(self.target_ids[0], self.target_ids[1], cmd, confirmation, *p)
        buf: bytes = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        return buf

    def heartbeat(self) -> bytes:
        """A ground station's HEARTBEAT (tells a ``udpin`` target where to send; never taken for an
        autopilot), or with ``autopilot_ids`` an autopilot's from those ids."""
        mav = self.autopilot or self.mav
        if self.autopilot is not None:
            msg = C.MAVLink_heartbeat_message(C.MAV_TYPE_QUADROTOR, C.MAV_AUTOPILOT_GENERIC,
                                              C.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 0, C.MAV_STATE_ACTIVE, 3)
        else:
            msg = C.MAVLink_heartbeat_message(C.MAV_TYPE_GCS, C.MAV_AUTOPILOT_INVALID, 0, 0,
                                              C.MAV_STATE_ACTIVE, 3)
        buf: bytes = msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        return buf

    def clock_request(self, hz: float) -> bytes:
        return self.command(C.MAV_CMD_SET_MESSAGE_INTERVAL, C.MAVLINK_MSG_ID_SYSTEM_TIME, 1e6 / hz)


def _wait(target: Target, watcher: Watcher, seconds: float, tick: Callable[[], None] | None = None,
          until: Callable[[], bool] | None = None) -> None:
    end = time.monotonic() + seconds
    while True:
        left = end - time.monotonic()
        if left <= 0 or (until is not None and until()):
            return
        select.select([target.sock], [], [], min(left, 0.05))
        target.drain(watcher)
        if tick is not None:
            tick()


def run(target: Target, cfg: FuzzConfig, *, pid: int | None = None, stderr_log: Path | None = None,
        progress: Callable[[int], None] | None = None) -> FuzzReport:
    """Settle, storm, watch afterwards, time a command; the report of it all."""
    watcher = Watcher(cfg.watch_ids)
    meter = _Meter(cfg.target_ids, cfg.autopilot_ids)
    gen = FrameGenerator(cfg.seed, cfg.target_ids, cfg.mix)
    report = FuzzReport()
    log_offset = stderr_log.stat().st_size if stderr_log is not None and stderr_log.exists() else 0
    if target.address is None:
        target.wait_first(watcher)
    next_clock = [0.0]

    def restore_streams() -> None:
        now = time.monotonic()
        if now >= next_clock[0]:
            next_clock[0] = now + RESTORE_PERIOD_S
            target.send(meter.heartbeat())
            if cfg.clock_hz > 0:
                target.send(meter.clock_request(cfg.clock_hz))
                # HEARTBEAT back to its default interval: liveness, not a fuzzed stream setting
                target.send(meter.command(C.MAV_CMD_SET_MESSAGE_INTERVAL, C.MAVLINK_MSG_ID_HEARTBEAT, 0))

    _wait(target, watcher, cfg.settle_s, restore_streams)
    if pid is not None:
        report.rss_before_kb = rss_kb(pid)
    kinds: Counter[str] = Counter()
    period = 1.0 / cfg.rate_fps if cfg.rate_fps > 0 else 0.0
    pool = [gen.frame(i) for i in range(min(cfg.pool, cfg.frames))]
    watcher.enter(Phase.DURING)
    t0 = time.monotonic()
    for i in range(cfg.frames):
        f = pool[i % len(pool)] if pool else gen.frame(i)
        if period:
            due = t0 + i * period
            while True:
                left = due - time.monotonic()
                if left <= 0:
                    break
                select.select([target.sock], [], [], left)
                target.drain(watcher)
        watcher.frame_index = i
        if not target.send(f.data):
            report.send_errors += 1
        kinds[f.kind.value] += 1
        report.bytes_sent += len(f.data)
        if i % READ_EVERY_FRAMES == 0:
            target.drain(watcher)
            restore_streams()
            if progress is not None:
                progress(i)
    report.storm_wall_s = time.monotonic() - t0
    report.frames_sent = cfg.frames
    report.frames_by_kind = dict(kinds)
    report.frames_per_s = cfg.frames / report.storm_wall_s if report.storm_wall_s > 0 else 0.0
    watcher.enter(Phase.AFTER)
    _wait(target, watcher, cfg.after_s, restore_streams)
    if cfg.command:
        for attempt in range(COMMAND_TRIES):
            n_acks = len(watcher.acks)
            sent = time.monotonic()
            target.send(meter.command(C.MAV_CMD_REQUEST_MESSAGE, C.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                                      confirmation=attempt))

            def answered(n: int = n_acks) -> bool:
                return any(c == C.MAV_CMD_REQUEST_MESSAGE for _, c, _r in watcher.acks[n:])
            _wait(target, watcher, COMMAND_TIMEOUT_S, until=answered)
            ack = next((w for w, c, _r in watcher.acks[n_acks:] if c == C.MAV_CMD_REQUEST_MESSAGE), None)
            report.command_rtts_s.append(None if ack is None else ack - sent)
    target.drain(watcher)
    watcher.finish()
    report.phases = {p.value: watcher.phases[p] for p in Phase}
    report.max_heartbeat_gap_s = watcher.max_heartbeat_gap_s
    report.max_gap_from_frame = watcher.max_gap_from_frame
    if pid is not None:
        report.rss_after_kb = rss_kb(pid)
        report.pid_alive = pid_alive(pid)
    if stderr_log is not None:
        try:
            with stderr_log.open("rb") as fh:
                fh.seek(log_offset)
                tail = fh.read().decode("utf-8", errors="replace")
        except OSError:
            tail = ""
        report.traceback = "Traceback" in tail
        if report.traceback:
            k = tail.index("Traceback")
            report.log_excerpt = tail[k:k + 2000]
    return report


# -- CLI ------------------------------------------------------------------------------------------------

def _address(text: str, what: str) -> tuple[str, int]:
    host, colon, port = text.rpartition(":")
    if not colon or not port.isdigit():
        raise FuzzError(f"{what} {text!r}: expected HOST:PORT")
    host = host or "127.0.0.1"
    if not socket.gethostbyname(host).startswith("127."):
        raise FuzzError(f"{what} {text!r}: the fuzzer talks to loopback only")
    return host, int(port)


def _ids(text: str, what: str) -> tuple[int, int]:
    a, colon, b = text.partition(":")
    try:
        ids = (int(a), int(b))
    except ValueError:
        raise FuzzError(f"{what} {text!r}: expected SYSID:COMPID") from None
    if not colon or not all(0 <= x <= 255 for x in ids):
        raise FuzzError(f"{what} {text!r}: expected SYSID:COMPID, each 0..255")
    return ids


def _kinds(text: str) -> dict[Kind, float]:
    names = [s.strip() for s in text.split(",") if s.strip()]
    try:
        chosen = {Kind(n) for n in names}
    except ValueError:
        raise FuzzError(f"--only {text!r}: kinds are {', '.join(k.value for k in Kind)}") from None
    return {k: w for k, w in DEFAULT_MIX.items() if k in chosen}


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tools.fuzz", description=__doc__.split("\n\n")[0])
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--listen", metavar="HOST:PORT",
                   help="bind here; the target sends to it (SITL --out udpout)")
    g.add_argument("--connect", metavar="HOST:PORT",
                   help="send to the target here (companion --master udpin)")
    p.add_argument("-n", "--frames", type=int, default=DEFAULT_FRAMES)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--rate", type=float, default=0.0, metavar="FPS", help="frames/s (default: unpaced)")
    p.add_argument("--target-ids", default="1:1", metavar="SYS:COMP",
                   help="ids put in target_system/target_component fields and used for the command")
    p.add_argument("--watch", default=None, metavar="SYS:COMP",
                   help="only this source's HEARTBEAT/stamps count (default: anything received)")
    p.add_argument("--pool", type=int, default=0, metavar="N",
                   help="send N distinct frames round-robin (a faster storm; default: every frame new)")
    p.add_argument("--only", default=None, metavar="KINDS", help="comma-separated frame kinds to send")
    p.add_argument("--as-autopilot", default=None, metavar="SYS:COMP",
                   help="send an autopilot's HEARTBEAT from these ids every 0.5 s (to fuzz a companion's "
                        "telemetry path: the storm's frames from these ids are then its autopilot's)")
    p.add_argument("--settle", type=float, default=2.0, metavar="S", help="watch this long before the storm")
    p.add_argument("--after", type=float, default=3.0, metavar="S", help="watch this long after it")
    p.add_argument("--clock-hz", type=float, default=10.0,
                   help="SYSTEM_TIME rate asked for, with HEARTBEAT at its default, every 0.5 s "
                        "(0: ask for nothing)")
    p.add_argument("--no-command", action="store_true", help="no command round trip after the storm")
    p.add_argument("--pid", type=int, default=None, help="the target's pid (RSS, alive)")
    p.add_argument("--stderr-log", type=Path, default=None, help="the target's stderr file (Traceback)")
    p.add_argument("--expect-speedup", type=float, default=None, metavar="X", help="the target's --speedup")
    p.add_argument("--json", type=Path, default=None, help="write the report here")
    a = p.parse_args(argv)
    try:
        if a.frames < 0:
            raise FuzzError(f"--frames {a.frames}: must be >= 0")
        if not (math.isfinite(a.rate) and a.rate >= 0):
            raise FuzzError(f"--rate {a.rate}: must be >= 0")
        if a.pid is not None and not pid_alive(a.pid):
            raise FuzzError(f"--pid {a.pid}: no such process")
        cfg = FuzzConfig(frames=a.frames, seed=a.seed, rate_fps=a.rate,
                         target_ids=_ids(a.target_ids, "--target-ids"),
                         watch_ids=None if a.watch is None else _ids(a.watch, "--watch"), settle_s=a.settle,
                         after_s=a.after, clock_hz=a.clock_hz, command=not a.no_command,
                         mix=None if a.only is None else _kinds(a.only), pool=max(0, a.pool),
                         autopilot_ids=(None if a.as_autopilot is None
                                        else _ids(a.as_autopilot, "--as-autopilot")))
        target = Target(listen=_address(a.listen, "--listen") if a.listen else None,
                        connect=_address(a.connect, "--connect") if a.connect else None)
    except FuzzError as e:
        print(f"tools.fuzz: {e}", file=sys.stderr)
        return 2
    step = max(1, a.frames // 10)

    def progress(i: int) -> None:
        if i and i % step < READ_EVERY_FRAMES:
            print(f"  {i} frames", file=sys.stderr, flush=True)
    try:
        report = run(target, cfg, pid=a.pid, stderr_log=a.stderr_log, progress=progress)
    except FuzzError as e:
        print(f"tools.fuzz: {e}", file=sys.stderr)
        return 1
    finally:
        target.close()
    print(report.text(a.expect_speedup), flush=True)
    if report.log_excerpt:
        print(report.log_excerpt)
    if a.json is not None:
        a.json.write_text(json.dumps(report.as_dict(), indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
