"""The link's transport: opening a connection and turning what it reads into messages.

Owns: opening a pymavlink connection bound to the project dialect (``udpin:``, ``udpout:``,
``tcp:``, a serial port ``/dev/ttyUSB0,57600``, a ``.tlog``; :mod:`companion.mavlink.connection`
binds it), the UDP receive buffer, which read path a connection takes (:class:`ReadPath`), and
the split of a UDP datagram into messages (:class:`DatagramSplitter`): packet boundaries from
the project's one framer (:mod:`companion.mavlink.framer`), the hot telemetry unpacked here,
everything else decoded by pymavlink. Must not touch: what the messages mean (the link's other
modules), the clocks.
"""

from __future__ import annotations

import enum
import errno
import socket
import struct
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from companion.link.records import LinkConfig, LinkError, LinkStats
from companion.mavlink import connection as mavconn
from companion.mavlink.dialect import mavftc
from companion.mavlink.framer import (
    CHECKSUM_LEN,
    INCOMPAT_SIGNED,
    SIGNATURE_LEN,
    STX_V2,
    V2_HEADER_LEN,
    packet_length,
    v2_msg_id,
)

#: A burst (the autopilot catching up, a scheduler hiccup here) must queue in the kernel, not be
#: dropped: 4 MB holds ~60k messages, many seconds of 2,000 messages/s.
UDP_RCVBUF_BYTES = 4 << 20
#: The largest read: a whole UDP datagram (or a TCP chunk).
MAX_READ_BYTES = 65536

MSG_ATTITUDE = mavftc.MAVLINK_MSG_ID_ATTITUDE
MSG_LOCAL_POSITION_NED = mavftc.MAVLINK_MSG_ID_LOCAL_POSITION_NED
MSG_SERVO_OUTPUT_RAW = mavftc.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW
MSG_ACTUATOR_OUTPUT_STATUS = mavftc.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS
MSG_EXTENDED_SYS_STATE = mavftc.MAVLINK_MSG_ID_EXTENDED_SYS_STATE

TELEMETRY = (MSG_ATTITUDE, MSG_LOCAL_POSITION_NED, MSG_SERVO_OUTPUT_RAW, MSG_ACTUATOR_OUTPUT_STATUS)

#: Messages the link decodes on a UDP link (everything else is logged but not decoded).
USED_MESSAGES = frozenset(TELEMETRY) | {
    mavftc.MAVLINK_MSG_ID_HEARTBEAT, mavftc.MAVLINK_MSG_ID_COMMAND_ACK, mavftc.MAVLINK_MSG_ID_STATUSTEXT,
    MSG_EXTENDED_SYS_STATE, mavftc.MAVLINK_MSG_ID_SYS_STATUS, mavftc.MAVLINK_MSG_ID_PARAM_VALUE,
    mavftc.MAVLINK_MSG_ID_MESSAGE_INTERVAL, mavftc.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
    mavftc.MAVLINK_MSG_ID_HOME_POSITION, mavftc.MAVLINK_MSG_ID_FTC_COMPENSATION_STATE,
    mavftc.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT,  # the ArduPilot plugin's script announcement
    mavftc.MAVLINK_MSG_ID_ESC_STATUS,  # the ESCs' speeds (companion.rotor_lost)
}

#: Offsets in a MAVLink 2 header (framer's layout: STX len incompat compat seq sysid compid msgid)
V2_INCOMPAT_OFFSET = 2
V2_SYSID_OFFSET = 5
V2_COMPID_OFFSET = 6

#: CRC-16/MCRF4XX as the dialect computes it (pymavlink's fastcrc); None: every packet takes
#: pymavlink's decoder.
_mcrf4xx = getattr(mavftc, "mcrf4xx", None)
#: The CRC's seed (X.25)
CRC_SEED = 0xFFFF


class ReadPath(enum.Enum):
    MESSAGES = 0  # mavutil recv_msg (serial, tlog: mavutil reads a tlog's record stamps)
    DATAGRAM = 1  # UDP: whole packets per read
    STREAM = 2  # TCP: parse_buffer (packets may straddle reads)


def read_path(conn: Any) -> ReadPath:
    """How the link reads ``conn``; ``conn.datagrams = True`` puts a test or benchmark
    connection on the UDP path."""
    kind = type(conn).__name__
    if kind == "mavudp" or getattr(conn, "datagrams", False):
        return ReadPath.DATAGRAM
    if kind in ("mavtcp", "mavtcpin"):
        return ReadPath.STREAM
    return ReadPath.MESSAGES


def is_tlog(master: str) -> bool:
    return master.lower().endswith((".tlog", ".mavlink")) and ":" not in master.split("/")[-1]


def open_connection(master: str, config: LinkConfig) -> Any:
    """Open a pymavlink connection bound to the mavftc dialect; :class:`LinkError` if it fails."""
    device, baud = master, config.baud
    if "," in master and not master.startswith(("udp", "tcp")):
        device, _, baud_s = master.partition(",")
        try:
            baud = int(baud_s)
        except ValueError:
            raise LinkError(f"--master {master!r}: baud rate {baud_s!r} is not an integer") from None
    if is_tlog(device) and not Path(device).is_file():
        raise LinkError(f"--master {master!r}: no such tlog file")
    try:
        conn = mavconn.open_connection(device, config.source_system, config.source_component, baud=baud)
    except (OSError, ValueError) as exc:
        raise LinkError(f"--master {master!r}: {exc}") from exc
    port = getattr(conn, "port", None)
    if type(conn).__name__ == "mavudp" and port is not None:
        try:
            port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, UDP_RCVBUF_BYTES)
        except OSError:
            pass
    if not mavconn.is_bound(conn):  # a pymavlink change would silently lose our messages
        raise LinkError(f"--master {master!r}: the connection does not parse the mavftc dialect")
    return conn


#: recvfrom errors that mean "nothing waiting" (as mavutil's own recv treats them)
_NOTHING_WAITING = (errno.EAGAIN, errno.EWOULDBLOCK, errno.ECONNREFUSED)


def recv_from(conn: Any, n: int) -> tuple[bytes, Any]:
    """One datagram and its source address. A pymavlink UDP connection's own ``recv`` hides the
    address, so its socket is read here, keeping what mavutil's ``recv`` records (a ``udpin``
    connection answers every client it has heard from). Anything else with ``recv_from`` (a test
    connection) is asked; without either the address is None."""
    port = getattr(conn, "port", None)
    if type(conn).__name__ == "mavudp" and port is not None:
        try:
            data, addr = port.recvfrom(n)
        except OSError as exc:
            if exc.errno in _NOTHING_WAITING:
                return b"", None
            raise
        if conn.udp_server:
            conn.clients.add(addr)
            conn.clients_last_alive[addr] = time.time()
        elif conn.broadcast:
            conn.last_address = addr
        return data, addr
    own = getattr(conn, "recv_from", None)
    if own is not None:
        data, addr = own(n)
        return data, addr
    return conn.recv(n), None


def _fast_decoder(cls: Any, unpacker: struct.Struct | None = None) -> tuple[Any, int, int, bytes]:
    """(struct unpacker, the bytes it reads, the full payload size, CRC_EXTRA byte) of one hot
    telemetry message; ``unpacker`` reads only a leading part of the payload (the motors' outputs
    of ACTUATOR_OUTPUT_STATUS, not all 32)."""
    u = unpacker or cls.unpacker
    return u, u.size, cls.unpacker.size, bytes((cls.crc_extra,))


def _actuator_head(n_rotors: int) -> struct.Struct:
    """ACTUATOR_OUTPUT_STATUS up to the motors' outputs: time_usec, active, actuator[:n]."""
    full = mavftc.MAVLink_actuator_output_status_message.unpacker.format
    if not str(full).startswith("<QI"):  # wire order (sorted by size) as the dialect packs it
        raise LinkError(f"unexpected ACTUATOR_OUTPUT_STATUS layout {full!r}")
    return struct.Struct(f"<QI{n_rotors}f")


class DatagramSplitter:
    """The messages of one UDP datagram: the hot telemetry as plain tuples, the rest decoded.

    pymavlink's decode builds a message object field by field (~9–13 µs per message here); the
    link needs only the values of its telemetry, so these are checked and unpacked here with the
    same checks (length, CRC with the message's CRC_EXTRA; MAVLink 2 trailing-zero truncation is
    undone by padding). A hot message is the tuple ``(msg_id, src_system, src_component,
    values)`` (values in wire order): a tuple, not a class, as one is made per message, 2,000 a
    second. A signed packet is decoded alike (its payload is where it is unsigned; the 13-byte
    signature block follows the CRC): it reaches the splitter only after its signature was
    verified. MAVLink 1 and bytes that do not frame take pymavlink's parser.
    tests/unit/test_link_frames.py checks the values equal pymavlink's.
    """

    def __init__(self, n_rotors: int, stats: LinkStats) -> None:
        self.stats = stats
        self._skip_ids = frozenset(mavftc.mavlink_map) - USED_MESSAGES
        self._fast = {
            MSG_ATTITUDE: _fast_decoder(mavftc.MAVLink_attitude_message),
            MSG_LOCAL_POSITION_NED: _fast_decoder(mavftc.MAVLink_local_position_ned_message),
            MSG_ACTUATOR_OUTPUT_STATUS: _fast_decoder(mavftc.MAVLink_actuator_output_status_message,
                                                      _actuator_head(n_rotors)),
            MSG_SERVO_OUTPUT_RAW: _fast_decoder(mavftc.MAVLink_servo_output_raw_message),
        }

    def split(self, mav: Any, data: bytes, log: Callable[[bytes, float], None] | None, wall_s: float,
              servo_skipped: bool) -> list[Any]:
        """``data``'s messages in order; each whole packet goes to ``log`` (the tlog) with
        ``wall_s``; SERVO_OUTPUT_RAW is not decoded when ``servo_skipped`` (its twin
        ACTUATOR_OUTPUT_STATUS is in use)."""
        out: list[Any] = []
        i, n = 0, len(data)
        skip, stats = self._skip_ids, self.stats
        fast_ids, crc16, append = self._fast, _mcrf4xx, out.append  # locals: this runs per message
        length_at, msg_id_at = packet_length, v2_msg_id
        # Offsets into ``data`` rather than a slice per packet: only the tlog and pymavlink's
        # decoder get a copy of one.
        while i < n:
            length = length_at(data, i) if data[i] == STX_V2 else 0
            end = i + length
            if not length or end > n:
                out.extend(mav.parse_buffer(data[i:]) or [])  # MAVLink 1, garbage, cut short
                break
            start, i = i, end
            msg_id = msg_id_at(data, start)
            if log is not None:
                log(data[start:end], wall_s)
            if msg_id in skip or (servo_skipped and msg_id == MSG_SERVO_OUTPUT_RAW):
                stats.not_decoded += 1
                continue
            fast = fast_ids.get(msg_id)
            if fast is not None and crc16 is not None:
                unpacker, need, size, crc_extra = fast
                p = start + V2_HEADER_LEN  # payload
                # little-endian, after the payload (and before a signature block)
                crc_at = end - CHECKSUM_LEN - (SIGNATURE_LEN if data[start + V2_INCOMPAT_OFFSET]
                                               & INCOMPAT_SIGNED else 0)
                mlen = crc_at - p
                # one CRC call over header, payload and CRC_EXTRA (a call costs more than the bytes)
                if mlen > size or crc16(data[start + 1:crc_at] + crc_extra, CRC_SEED) != (
                        data[crc_at] | (data[crc_at + 1] << 8)):
                    stats.unknown += 1  # bad CRC or length
                    continue
                if mlen >= need:
                    values = unpacker.unpack_from(data, p)
                else:  # MAVLink 2 trailing-zero truncation: pad back
                    values = unpacker.unpack(data[p:p + mlen] + bytes(need - mlen))
                append((msg_id, data[start + V2_SYSID_OFFSET], data[start + V2_COMPID_OFFSET], values))
                continue
            try:
                out.append(mav.decode(bytearray(data[start:end])))
            except mavftc.MAVError:
                stats.unknown += 1  # bad CRC or length
        return out


__all__ = ["MAX_READ_BYTES", "TELEMETRY", "UDP_RCVBUF_BYTES", "USED_MESSAGES", "DatagramSplitter", "ReadPath",
           "is_tlog", "open_connection", "read_path", "recv_from"]
