"""The project's one MAVLink framer: where packets start and end in a byte buffer, without decoding.

Owns: the MAVLink 2 (and 1) packet layout — start byte, header, payload length, signature — and
the ``.tlog`` record layout (an 8-byte big-endian µs stamp before each packet); checking a
packet's CRC with its message's CRC_EXTRA. Must not touch: sockets, files, message semantics
(decoding a payload is the dialect's job, :mod:`companion.mavlink.dialect`).

Why a framer of our own beside pymavlink's parser: pymavlink decodes every packet into an object
(~8–13 µs each); the link, the pair runner's tlog reader and the tests need only a few message
types out of thousands a second, so they find packet boundaries here and decode only what they
use. Packet layout (MAVLink 2, https://mavlink.io/en/guide/serialization.html)::

    0xFD len incompat compat seq sysid compid msgid(3, little-endian) payload[len] crc(2) [sig(13)]

MAVLink 1: ``0xFE len seq sysid compid msgid payload[len] crc(2)``.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import NamedTuple

STX_V2 = 0xFD
STX_V1 = 0xFE
V2_HEADER_LEN = 10  # STX .. msgid
V1_HEADER_LEN = 6
CHECKSUM_LEN = 2
SIGNATURE_LEN = 13  # link id (1) + timestamp (6) + signature (6)
INCOMPAT_SIGNED = 0x01
#: the smallest whole MAVLink 2 packet (empty payload, unsigned)
MIN_V2_PACKET_LEN = V2_HEADER_LEN + CHECKSUM_LEN
#: the largest payload a length byte can say
MAX_PAYLOAD_LEN = 255
#: the largest packet (MAVLink 2, signed, the largest payload)
MAX_PACKET_LEN = MIN_V2_PACKET_LEN + MAX_PAYLOAD_LEN + SIGNATURE_LEN
#: bytes of the time stamp before each packet in a .tlog
TLOG_STAMP_LEN = 8
#: the CRC's seed (CRC-16/MCRF4XX, X.25)
CRC_SEED = 0xFFFF


class Packet(NamedTuple):
    """One packet's place in a buffer: ``buf[start:end]`` is the whole packet."""

    msg_id: int
    sysid: int
    compid: int
    start: int
    end: int
    signed: bool


def packet_length(buf: bytes | bytearray | memoryview, i: int = 0) -> int:
    """Length of the packet starting at ``buf[i]`` (header, payload, CRC, signature), or 0 when
    ``buf[i]`` is not a MAVLink start byte or its header is not all there yet."""
    n = len(buf) - i
    if n < 2:
        return 0
    stx = buf[i]
    if stx == STX_V2:
        if n < 3:
            return 0
        return MIN_V2_PACKET_LEN + buf[i + 1] + (SIGNATURE_LEN if buf[i + 2] & INCOMPAT_SIGNED else 0)
    if stx == STX_V1:
        return V1_HEADER_LEN + buf[i + 1] + CHECKSUM_LEN
    return 0


def v2_msg_id(buf: bytes | bytearray | memoryview, start: int) -> int:
    """The 24-bit message id of the MAVLink 2 packet at ``start``."""
    return buf[start + 7] | (buf[start + 8] << 8) | (buf[start + 9] << 16)


def packet_at(buf: bytes | bytearray | memoryview, start: int) -> Packet | None:
    """The whole packet at ``start``, or None if there is none (not a start byte, cut short)."""
    length = packet_length(buf, start)
    if not length or start + length > len(buf):
        return None
    if buf[start] == STX_V2:
        return Packet(v2_msg_id(buf, start), buf[start + 5], buf[start + 6], start, start + length,
                      bool(buf[start + 2] & INCOMPAT_SIGNED))
    return Packet(buf[start + 5], buf[start + 3], buf[start + 4], start, start + length, False)


def iter_packets(buf: bytes | bytearray | memoryview, start: int = 0) -> Iterator[Packet]:
    """The packets of a buffer that holds whole packets back to back (a UDP datagram), in order.
    Stops at the first byte that does not start a whole packet; :func:`unframed_tail` says where."""
    i, n = start, len(buf)
    while i < n:
        p = packet_at(buf, i)
        if p is None:
            return
        yield p
        i = p.end


def unframed_tail(buf: bytes | bytearray | memoryview, start: int = 0) -> int:
    """Offset of the first byte after ``start`` that :func:`iter_packets` could not frame
    (``len(buf)`` when every byte was framed)."""
    i = start
    for p in iter_packets(buf, start):
        i = p.end
    return i


class TlogRecord(NamedTuple):
    """One .tlog record: the recorder's µs stamp and the packet after it."""

    t_usec: int
    packet: Packet


def iter_tlog(buf: bytes | bytearray | memoryview, start: int = 0) -> Iterator[TlogRecord]:
    """The records of a .tlog's bytes, in file order; stops at the first record that does not
    frame (a file cut mid-packet by a killed writer): ``record.packet.end`` of the last one
    yielded is where the clean part ends."""
    i, n = start, len(buf)
    while i + TLOG_STAMP_LEN < n:
        p = packet_at(buf, i + TLOG_STAMP_LEN)
        if p is None:
            return
        yield TlogRecord(int.from_bytes(buf[i:i + TLOG_STAMP_LEN], "big"), p)
        i = p.end


def v2_crc_ok(buf: bytes | bytearray | memoryview, p: Packet, crc_extra: int,
              crc16: Callable[[bytes, int], int]) -> bool:
    """Whether the MAVLink 2 packet ``p`` carries the right CRC for a message with ``crc_extra``.

    ``crc16(data, seed)`` is CRC-16/MCRF4XX (X.25), as the dialect module binds it
    (pymavlink's ``fastcrc``); passed in so this module imports nothing of pymavlink."""
    data = bytes(buf) if isinstance(buf, memoryview) else buf
    return v2_crc_ok_at(data, p.start, v2_crc_offset(data, p.start, p.end), bytes((crc_extra,)), crc16)


def v2_crc_offset(buf: bytes | bytearray | memoryview, start: int, end: int) -> int:
    """Where the CRC of the MAVLink 2 packet ``buf[start:end]`` is: after its payload, before a
    signature block."""
    return end - CHECKSUM_LEN - (SIGNATURE_LEN if buf[start + 2] & INCOMPAT_SIGNED else 0)


def v2_crc_ok_at(buf: bytes | bytearray, start: int, crc_at: int, crc_extra: bytes,
                 crc16: Callable[[bytes, int], int], seed: int = CRC_SEED) -> bool:
    """:func:`v2_crc_ok` by offsets, for a per-message path: the packet starts at ``start``, its
    CRC is at ``crc_at`` (:func:`v2_crc_offset`), ``crc_extra`` is the message's CRC_EXTRA as one
    byte. One CRC call over header, payload and CRC_EXTRA (a call costs more than the bytes)."""
    return crc16(buf[start + 1:crc_at] + crc_extra, seed) == (buf[crc_at] | (buf[crc_at + 1] << 8))  # type: ignore[arg-type]


__all__ = [
    "CHECKSUM_LEN", "INCOMPAT_SIGNED", "MAX_PACKET_LEN", "MAX_PAYLOAD_LEN", "MIN_V2_PACKET_LEN",
    "SIGNATURE_LEN", "STX_V1", "STX_V2",
    "TLOG_STAMP_LEN", "V1_HEADER_LEN", "V2_HEADER_LEN", "Packet", "TlogRecord", "iter_packets",
    "iter_tlog", "packet_at", "packet_length", "unframed_tail", "v2_crc_offset", "v2_crc_ok", "v2_crc_ok_at",
    "v2_msg_id", "CRC_SEED",
]
