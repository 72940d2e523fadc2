"""Cached MAVLink 2 packing of the messages the SITL sends, byte for byte as pymavlink.

Owns: :class:`HotPacker` (one message class: its payload ``struct.Struct``, the field getter,
its id bytes and CRC_EXTRA, all computed once) and :data:`HOT_PACKERS` (the messages of every
telemetry frame and the heartbeat, and the SITL's other messages without text). A packet is
what pymavlink's ``msg.pack(mav)`` returns with its signing off: the payload packed with the
message class's own struct, trailing zero bytes cut (never the first byte: MAVLink 2 payload
truncation), the header with the link's sequence number and ids, the CRC-16/MCRF4XX over
header and payload and CRC_EXTRA. Signing stays the link's
(:class:`companion.mavlink.signing.Signer` signs the packet this returns, as it signs
pymavlink's). ``tests/unit/test_sitl_endpoint_packer.py`` holds it to pymavlink's bytes.
Must not touch: the sequence number (the link owns and advances it), sockets, what the fields
mean (:mod:`sitl.telemetry` builds the messages).

Why: pymavlink's ``pack`` rebuilds a header object, a bytearray and a CRC object per message
(~5-12 µs); at 100 Hz telemetry that was most of what a frame cost.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Sequence
from operator import attrgetter
from typing import Any, NamedTuple

from companion.mavlink.dialect import mavftc
from companion.mavlink.framer import STX_V2

C = mavftc

#: the header after the start byte: len incompat compat seq sysid compid (msgid follows)
_HEAD = struct.Struct("<BBBBBB")
_CRC = struct.Struct("<H")
_STX = bytes((STX_V2,))
CRC_SEED = 0xFFFF
#: the unsigned packet: incompat and compat flags 0 (the Signer sets the SIGNED flag)
NO_FLAGS = 0


def _crc16_python(data: bytes, crc: int) -> int:
    """CRC-16/MCRF4XX, for a pymavlink without fastcrc (the dialect's own slow path)."""
    x = C.x25crc()
    x.crc = crc
    x.accumulate(data)
    return int(x.crc)


#: the dialect's binding of fastcrc's CRC-16/MCRF4XX (None when fastcrc is missing)
_crc16: Callable[[bytes, int], int] = getattr(C, "mcrf4xx", None) or _crc16_python


class HotPacker:
    """Packs messages of one generated class; :meth:`pack` equals ``msg.pack(mav)`` unsigned."""

    def __init__(self, cls: Any) -> None:
        types = dict(zip(cls.fieldnames, cls.fieldtypes, strict=True))
        names = list(cls.ordered_fieldnames)
        lengths = list(cls.array_lengths)
        if any(types[n] == "char" for n in names):
            raise ValueError(f"{cls.msgname}: char fields are not packed here")
        self.msg_id = int(cls.id)
        self.msgname = str(cls.msgname)
        self.crc_extra = int(cls.crc_extra)
        self._struct = cls.unpacker  # the class's own payload layout, the one its pack() uses
        decl = list(cls.fieldnames)  # the constructor's order
        self._get = attrgetter(*decl)
        array = dict(zip(names, (n > 0 for n in lengths), strict=True))
        #: per wire field: its index in the constructor's order, and whether it is an array
        self._wire = tuple((decl.index(n), array[n]) for n in names)
        self._plain = all(i == j and not arr for j, (i, arr) in enumerate(self._wire))
        self._id_bytes = bytes((self.msg_id & 0xFF, (self.msg_id >> 8) & 0xFF, self.msg_id >> 16))
        self._extra = bytes((self.crc_extra,))

    def __deepcopy__(self, memo: dict[int, Any]) -> HotPacker:
        # immutable once built (a layout and a getter): a copied endpoint shares it
        return self

    def payload_of_args(self, args: Sequence[Any]) -> bytes:
        """The truncated payload of the message ``cls(*args)`` would be (trailing zero bytes cut,
        at least one byte kept), without building it."""
        if self._plain:
            body = self._struct.pack(*args)
        else:
            flat: list[Any] = []
            for i, arr in self._wire:
                if arr:
                    flat.extend(args[i])
                else:
                    flat.append(args[i])
            body = self._struct.pack(*flat)
        return body.rstrip(b"\0") or body[:1]

    def payload(self, msg: Any) -> bytes:
        """The truncated payload of ``msg``."""
        return self.payload_of_args(self._get(msg))

    def packet(self, payload: bytes, seq: int, sysid: int, compid: int) -> bytes:
        """The unsigned MAVLink 2 packet of a payload (from :meth:`payload`)."""
        head = _HEAD.pack(len(payload), NO_FLAGS, NO_FLAGS, seq, sysid, compid) + self._id_bytes + payload
        return _STX + head + _CRC.pack(_crc16(head + self._extra, CRC_SEED))

    def pack(self, msg: Any, seq: int, sysid: int, compid: int) -> bytes:
        return self.packet(self.payload(msg), seq, sysid, compid)


class Packed(NamedTuple):
    """A hot message as its payload, built once per frame and packed per link (seq, signature)."""

    packer: HotPacker
    payload: bytes

    def get_type(self) -> str:
        """The message's name, as pymavlink's ``get_type`` gives it (for whatever looks at what is sent)."""
        return self.packer.msgname


#: the messages of every frame at the telemetry rate, the truth stream, and the heartbeat
HOT_MESSAGES = (C.MAVLink_heartbeat_message, C.MAVLink_attitude_message,
                C.MAVLink_local_position_ned_message, C.MAVLink_servo_output_raw_message,
                C.MAVLink_actuator_output_status_message, C.MAVLink_ftc_sim_truth_message,
                C.MAVLink_esc_status_message)
#: the other messages without text the SITL sends (the slower streams, answers): packed here too
#: (pymavlink's pack of one costs 5-12 µs; at 10 Hz GLOBAL_POSITION_INT alone is a visible share
#: of a real-time loop)
OTHER_MESSAGES = (C.MAVLink_global_position_int_message, C.MAVLink_sys_status_message,
                  C.MAVLink_extended_sys_state_message, C.MAVLink_home_position_message,
                  C.MAVLink_system_time_message, C.MAVLink_ftc_compensation_state_message,
                  C.MAVLink_command_ack_message, C.MAVLink_message_interval_message,
                  C.MAVLink_timesync_message, C.MAVLink_autopilot_version_message)
#: by message class, not id: ``msg.id`` is a field of some messages (STATUSTEXT's chunk id)
HOT_PACKERS: dict[type, HotPacker] = {cls: HotPacker(cls) for cls in HOT_MESSAGES + OTHER_MESSAGES}


__all__ = ["HOT_MESSAGES", "HOT_PACKERS", "OTHER_MESSAGES", "HotPacker", "Packed"]
