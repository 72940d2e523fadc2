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
import select
import selectors
import socket
import struct
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from companion.link.records import LinkConfig, LinkError, LinkStats
from companion.mavlink import connection as mavconn
from companion.mavlink.dialect import mavftc
from companion.mavlink.framer import (
    CHECKSUM_LEN,
    CRC_SEED,
    INCOMPAT_SIGNED,
    MIN_V2_PACKET_LEN,
    SIGNATURE_LEN,
    STX_V1,
    STX_V2,
    TLOG_STAMP_LEN,
    V1_HEADER_LEN,
    V2_HEADER_LEN,
    v2_crc_offset,
    v2_crc_ok_at,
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
V2_MSGID_OFFSET = 7  # three bytes, little-endian
#: Offsets in a MAVLink 1 header (STX len seq sysid compid msgid)
V1_SYSID_OFFSET = 3
V1_COMPID_OFFSET = 4
V1_MSGID_OFFSET = 5

#: CRC-16/MCRF4XX as the dialect computes it (pymavlink's fastcrc); None: every packet takes
#: pymavlink's decoder.
_mcrf4xx = getattr(mavftc, "mcrf4xx", None)
#: A .tlog record's µs stamp → s, as pymavlink's tlog reader converts it (bit for bit: a
#: replay's clock is these values)
TLOG_S_PER_US = 1.0e-6


class ReadPath(enum.Enum):
    MESSAGES = 0  # mavutil recv_msg (serial)
    DATAGRAM = 1  # UDP: whole packets per read
    STREAM = 2  # TCP: parse_buffer (packets may straddle reads)
    TLOG = 3  # a .tlog read whole (TlogReader): records framed here, stamps from the file


def read_path(conn: Any) -> ReadPath:
    """How the link reads ``conn``; ``conn.datagrams = True`` puts a test or benchmark
    connection on the UDP path."""
    kind = type(conn).__name__
    if isinstance(conn, TlogReader):
        return ReadPath.TLOG
    if kind == "mavudp" or getattr(conn, "datagrams", False):
        return ReadPath.DATAGRAM
    if kind in ("mavtcp", "mavtcpin"):
        return ReadPath.STREAM
    return ReadPath.MESSAGES


class InputWait:
    """Waits for a connection's input without reading it: one poller on its file descriptor
    (a pymavlink connection's ``fd``: the UDP or TCP socket, the serial port), Linux's epoll
    itself where there is one (what ``selectors`` would pick, without its Python layer per
    call), else the platform's selector. A connection without one (a test's or a benchmark's)
    is asked to wait itself (its ``select``)."""

    def __init__(self, conn: Any) -> None:
        self._conn = conn
        fd = getattr(conn, "fd", None)
        self._fd = fd if isinstance(fd, int) else -1
        self._epoll: Any = None
        self._selector: selectors.BaseSelector | None = None
        #: ``poll(timeout_s)``: whether input is waiting (None: no descriptor)
        self._poll: Callable[[float], bool] | None = None
        if self._fd >= 0:
            self._register(self._fd)

    def _register(self, fd: int) -> None:
        if hasattr(select, "epoll"):
            ep = self._epoll = select.epoll()
            ep.register(fd, select.EPOLLIN)
            poll = ep.poll
            self._poll = lambda timeout_s: bool(poll(timeout_s))
        else:
            sel = self._selector = selectors.DefaultSelector()
            sel.register(fd, selectors.EVENT_READ)
            self._poll = lambda timeout_s: bool(sel.select(timeout_s))
        self._fd = fd

    def wait(self, timeout_s: float) -> bool:
        """Until input is waiting or ``timeout_s`` passed; whether input is waiting (a
        connection without a descriptor answers True: only a read can tell)."""
        poll = self._poll
        if poll is None:
            self._conn.select(timeout_s)
            return True
        if self._conn.fd != self._fd:  # a TCP connection that reconnected has a new socket
            self.close()
            self._register(self._conn.fd)
            poll = self._poll
            assert poll is not None
        return poll(timeout_s)

    @property
    def polls(self) -> bool:
        """Whether a poller watches the descriptor (else :meth:`wait` and :meth:`ready` answer
        True: only a read can tell)."""
        return self._poll is not None

    def ready(self) -> bool:
        """Whether input is waiting now (no wait): what a read would find, without the read
        (a connection without a descriptor answers True: only a read can tell)."""
        poll = self._poll
        return True if poll is None else poll(0.0)

    def close(self) -> None:
        if self._epoll is not None:
            self._epoll.close()
        if self._selector is not None:
            self._selector.close()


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


#: A datagram reader: the next datagram and its source address, (b"", None) when none is waiting.
DatagramRead = Callable[[], tuple[bytes, Any]]


def datagram_reader(conn: Any, n: int = MAX_READ_BYTES) -> DatagramRead:
    """The reader of ``conn``'s datagrams (at most ``n`` bytes each), with their source address.

    A pymavlink UDP connection's own ``recv`` hides the address and costs a few µs per datagram
    in bookkeeping, so its socket is read here, keeping what mavutil's ``recv`` records (a
    ``udpin`` connection answers every client it has heard from; a broadcast one the last).
    Anything else with ``recv_from`` (a test connection) is asked; without either the address
    is None."""
    port = getattr(conn, "port", None)
    if type(conn).__name__ == "mavudp" and port is not None:
        recvfrom = port.recvfrom
        server, broadcast = conn.udp_server, conn.broadcast
        clients, last_alive = conn.clients, conn.clients_last_alive

        def read_socket() -> tuple[bytes, Any]:
            try:
                data, addr = recvfrom(n)
            except OSError as exc:
                if exc.errno in _NOTHING_WAITING:
                    return b"", None
                raise
            if server:
                clients.add(addr)
                last_alive[addr] = time.time()
            elif broadcast:
                conn.last_address = addr
            return data, addr

        return read_socket
    own = getattr(conn, "recv_from", None)
    if own is not None:
        return lambda: own(n)  # type: ignore[no-any-return]
    return lambda: (conn.recv(n), None)


#: How a hot telemetry message is unpacked (:func:`hot_decoders`): its unpacker, the bytes that
#: reads, the full payload size, its CRC_EXTRA byte.
HotDecoder = tuple[struct.Struct, int, int, bytes]


def _fast_decoder(cls: Any, unpacker: struct.Struct | None = None) -> HotDecoder:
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


def hot_decoders(n_rotors: int) -> dict[int, HotDecoder]:
    """The decoders of the hot telemetry (:func:`hot_values`), by message id."""
    return {
        MSG_ATTITUDE: _fast_decoder(mavftc.MAVLink_attitude_message),
        MSG_LOCAL_POSITION_NED: _fast_decoder(mavftc.MAVLink_local_position_ned_message),
        MSG_ACTUATOR_OUTPUT_STATUS: _fast_decoder(mavftc.MAVLink_actuator_output_status_message,
                                                  _actuator_head(n_rotors)),
        MSG_SERVO_OUTPUT_RAW: _fast_decoder(mavftc.MAVLink_servo_output_raw_message),
        mavftc.MAVLINK_MSG_ID_ESC_STATUS: _fast_decoder(mavftc.MAVLink_esc_status_message),
    }


def hot_values(data: bytes, start: int, end: int, decoder: HotDecoder) -> tuple[Any, ...] | None:
    """The field values (wire order) of the MAVLink 2 hot telemetry packet ``data[start:end]``,
    or None when its CRC or length is wrong (pymavlink's checks, without its message object).
    Only where the dialect has its CRC function (the callers' condition for the hot path)."""
    unpacker, need, size, crc_extra = decoder
    p = start + V2_HEADER_LEN  # payload
    # v2_crc_offset inline (this runs per message): after the payload, before a signature block
    crc_at = end - CHECKSUM_LEN - (SIGNATURE_LEN if data[start + V2_INCOMPAT_OFFSET] & INCOMPAT_SIGNED else 0)
    mlen = crc_at - p
    # v2_crc_ok_at inline, likewise: one CRC call over header, payload and CRC_EXTRA
    if mlen > size or _mcrf4xx(data[start + 1:crc_at] + crc_extra, CRC_SEED) != (  # type: ignore[misc]
            data[crc_at] | (data[crc_at + 1] << 8)):
        return None
    if mlen >= need:
        return unpacker.unpack_from(data, p)
    return unpacker.unpack(data[p:p + mlen] + bytes(need - mlen))  # trailing-zero truncation: pad back


#: Takes each hot telemetry message of a datagram: (its values in wire order, the caller's ``out``)
HotHandler = Callable[[tuple[Any, ...], Any], None]
#: Takes each other message of a datagram, decoded: (the message object, the caller's ``out``)
MessageHandler = Callable[[Any, Any], None]
#: The (system id, component id) whose hot telemetry is handed over, asked again after each
#: decoded message (a HEARTBEAT may have found the autopilot); None: every source's
SourceIds = Callable[[], tuple[int, int] | None]


def _append_message(msg: Any, out: list[Any]) -> None:
    out.append(msg)


def _any_source() -> None:
    return None


def _collect_hot(msg_id: int, ids: tuple[int, int]) -> HotHandler:
    """:meth:`DatagramSplitter.split`'s handler: appends ``(msg_id, src_system, src_component,
    values)``."""
    def collect(values: tuple[Any, ...], out: list[Any]) -> None:
        out.append((msg_id, *ids, values))
    return collect


class DatagramSplitter:
    """The messages of one UDP datagram: the hot telemetry as plain tuples, the rest decoded.

    pymavlink's decode builds a message object field by field (~9–13 µs per message here); the
    link needs only the values of its telemetry, so these are checked and unpacked here with the
    same checks (length, CRC with the message's CRC_EXTRA; MAVLink 2 trailing-zero truncation is
    undone by padding). A hot message from the source asked for is handed straight to its
    handler (:meth:`dispatch`, one table by message id: no layer between the socket's datagram
    and the frame assembly) as its values in wire order, no object made; :meth:`split` makes the
    tuple ``(msg_id, src_system, src_component, values)``. A signed packet is decoded alike (its
    payload is where it is unsigned; the 13-byte signature block follows the CRC): it reaches
    the splitter only after its signature was verified. MAVLink 1 and bytes that do not frame
    take pymavlink's parser. tests/unit/test_link_frames.py checks the values equal pymavlink's.
    """

    def __init__(self, n_rotors: int, stats: LinkStats) -> None:
        self.stats = stats
        self._skip_ids = frozenset(mavftc.mavlink_map) - USED_MESSAGES
        self._fast = hot_decoders(n_rotors)

    def split(self, mav: Any, data: bytes, log: Callable[[bytes, float], None] | None, wall_s: float,
              servo_skipped: bool) -> list[Any]:
        """``data``'s messages in order; each whole packet goes to ``log`` (the tlog) with
        ``wall_s``; SERVO_OUTPUT_RAW is not decoded when ``servo_skipped`` (its twin
        ACTUATOR_OUTPUT_STATUS is in use)."""
        packets, tail = self.packets(data)
        if log is not None:
            for p in packets:
                log(p, wall_s)
        out: list[Any] = []
        for p in packets:  # a packet at a time: its source ids go into its tuple
            ids = (p[V2_SYSID_OFFSET], p[V2_COMPID_OFFSET])
            hot = {mid: _collect_hot(mid, ids) for mid in self._fast}
            self.dispatch(mav, [p], b"", servo_skipped, hot, _any_source, _append_message, out)
        self.dispatch(mav, [], tail, servo_skipped, {}, _any_source, _append_message, out)
        return out

    @staticmethod
    def packets(data: bytes) -> tuple[list[bytes], bytes]:
        """The whole MAVLink 2 packets ``data`` starts with, each its own bytes, and the rest
        from the first byte that does not start a whole one (MAVLink 1, garbage, a packet cut
        short; b"" when every byte was framed). The framer's packet_length inline: this runs per
        packet."""
        out: list[bytes] = []
        i, n = 0, len(data)
        while i + 2 < n and data[i] == STX_V2:
            end = i + MIN_V2_PACKET_LEN + data[i + 1] + (
                SIGNATURE_LEN if data[i + V2_INCOMPAT_OFFSET] & INCOMPAT_SIGNED else 0)
            if end > n:
                break
            out.append(data[i:end])
            i = end
        return out, (data[i:] if i < n else b"")

    def dispatch(self, mav: Any, packets: list[bytes], tail: bytes, servo_skipped: bool,
                 hot: Mapping[int, HotHandler], source: SourceIds, on_message: MessageHandler,
                 out: Any) -> int:
        """Each of ``packets`` in order to its handler in ``hot`` (hot telemetry, CRC and length
        checked, from the ids ``source()`` gives) or to ``on_message`` (decoded by pymavlink),
        then ``tail``'s messages (pymavlink's parser) to ``on_message``; each with ``out``. Every
        hot message counts in ``messages_in`` (what ``on_message`` gets counts there itself);
        one from another source counts as ``not_autopilot``. What no consumer uses,
        SERVO_OUTPUT_RAW when ``servo_skipped``, and what fails its checks are counted, not
        handed over. Returns how many were handed over (hot ones from any source)."""
        skip, stats = self._skip_ids, self.stats
        fast_ids, crc16, unpack = self._fast, _mcrf4xx, hot_values  # locals: this runs per message
        ids = source()
        handed = 0
        for p in packets:
            msg_id = p[V2_MSGID_OFFSET] | (p[V2_MSGID_OFFSET + 1] << 8) | (p[V2_MSGID_OFFSET + 2] << 16)
            if msg_id in skip or (servo_skipped and msg_id == MSG_SERVO_OUTPUT_RAW):
                stats.not_decoded += 1
                continue
            fast = fast_ids.get(msg_id)
            if fast is not None and crc16 is not None:
                values = unpack(p, 0, len(p), fast)
                if values is None:
                    stats.unknown += 1  # bad CRC or length
                    continue
                handed += 1
                stats.messages_in += 1
                if ids is None or (p[V2_SYSID_OFFSET], p[V2_COMPID_OFFSET]) == ids:
                    hot[msg_id](values, out)
                else:
                    stats.not_autopilot += 1
                continue
            try:
                msg = mav.decode(bytearray(p))
            except mavftc.MAVError:
                stats.unknown += 1  # bad CRC or length
                continue
            handed += 1
            on_message(msg, out)
            ids = source()
        if tail:
            for msg in mav.parse_buffer(tail) or []:
                handed += 1
                on_message(msg, out)
        return handed


#: What a replayed record is (:class:`TlogReader`), for the link's replay handler:
REC_DECODED = 0  # a message object (pymavlink's decode): what the link or the app reads
REC_HOT = 1  # hot telemetry as its values (hot_values)
REC_UNUSED = 2  # a message of the dialect no consumer uses, its CRC good: not decoded
REC_BAD = 3  # not in the dialect, or a bad CRC or length (pymavlink: BAD_DATA / unknown)
#: A .tlog record's stamp (framer: TLOG_STAMP_LEN bytes, big-endian µs)
_TLOG_STAMP = struct.Struct(">Q")
#: Records handed over per read (the link's poll takes what it has room for, keeps the rest)
TLOG_RECORDS_PER_READ = 500


class TlogReader:
    """A ``.tlog`` replayed from memory, its records framed by the project's framer.

    A replay needs only what a consumer uses: each record is sorted by its message id before any
    decoding (:data:`USED_MESSAGES` are decoded, the hot telemetry unpacked by
    :func:`hot_values`, the rest only CRC-checked, since an unused message of the autopilot's
    still says it is alive), so ~98 % of a recording never reaches pymavlink's decoder. A record
    is ``(t_s, kind, msg_id, sysid, compid, payload)``: the recorder's stamp (converted as
    pymavlink's tlog reader does), one of the ``REC_*`` kinds, the payload (a message object with
    ``_timestamp``, a tuple of values, or None). Reading stops at the first record that does not
    frame (a file cut by a killed writer), as :func:`companion.mavlink.framer.iter_tlog` does.
    Must not touch what the records mean (the link's).
    """

    #: no descriptor to wait on: a replay never waits
    fd = None

    def __init__(self, path: str | Path, n_rotors: int) -> None:
        from companion.mavlink.connection import new_parser

        self.data = Path(path).read_bytes()
        self.mav = new_parser()
        self._pos = 0
        self._hot = hot_decoders(n_rotors) if _mcrf4xx is not None else {}
        self._used = USED_MESSAGES
        self._crc_extra = {mid: bytes((cls.crc_extra,)) for mid, cls in mavftc.mavlink_map.items()}

    def read(self, n: int = TLOG_RECORDS_PER_READ) -> list[tuple[float, int, int, int, int, Any]]:
        """Up to ``n`` records; [] at the end."""
        data, i = self.data, self._pos
        end_of_data = len(data)
        out: list[tuple[float, int, int, int, int, Any]] = []
        append = out.append
        hot, used, crc_extra, crc16 = self._hot, self._used, self._crc_extra, _mcrf4xx
        decode, mav_error, stamp_at = self.mav.decode, mavftc.MAVError, _TLOG_STAMP.unpack_from
        # The framer's packet_at inline (this runs per record, 400 a second of a recording): a
        # MAVLink 2 packet's length from its header, MAVLink 1's likewise, and only a whole one.
        for _ in range(n):
            start = i + TLOG_STAMP_LEN
            if start >= end_of_data:
                break
            stx = data[start]
            v2 = stx == STX_V2
            if v2 and start + 2 < end_of_data:
                end = start + MIN_V2_PACKET_LEN + data[start + 1] + (
                    SIGNATURE_LEN if data[start + V2_INCOMPAT_OFFSET] & INCOMPAT_SIGNED else 0)
            elif stx == STX_V1 and start + 1 < end_of_data:
                end = start + V1_HEADER_LEN + data[start + 1] + CHECKSUM_LEN
            else:
                end = end_of_data + 1  # not a packet (or its header cut)
            if end > end_of_data:
                i = end_of_data  # the clean part ends here
                break
            if v2:
                m = start + V2_MSGID_OFFSET
                mid = data[m] | (data[m + 1] << 8) | (data[m + 2] << 16)
                sysid, compid = data[start + V2_SYSID_OFFSET], data[start + V2_COMPID_OFFSET]
            else:
                mid = data[start + V1_MSGID_OFFSET]
                sysid, compid = data[start + V1_SYSID_OFFSET], data[start + V1_COMPID_OFFSET]
            t_s = stamp_at(data, i)[0] * TLOG_S_PER_US
            i = end
            decoder = hot.get(mid) if v2 else None
            if decoder is not None:
                values = hot_values(data, start, end, decoder)
                append((t_s, REC_BAD, mid, sysid, compid, None) if values is None else
                       (t_s, REC_HOT, mid, sysid, compid, values))
            elif mid in used or not v2 or crc16 is None:
                try:
                    msg = decode(bytearray(data[start:end]))
                except mav_error:
                    append((t_s, REC_BAD, mid, sysid, compid, None))
                    continue
                msg._timestamp = t_s
                append((t_s, REC_DECODED, mid, sysid, compid, msg))
            else:
                extra = crc_extra.get(mid)
                good = extra is not None and v2_crc_ok_at(data, start, v2_crc_offset(data, start, end), extra,
                                                          crc16)
                append((t_s, REC_UNUSED if good else REC_BAD, mid, sysid, compid, None))
        self._pos = i
        return out

    def close(self) -> None:
        self.data = b""


__all__ = ["MAX_READ_BYTES", "TELEMETRY", "UDP_RCVBUF_BYTES", "USED_MESSAGES", "DatagramSplitter",
           "InputWait", "ReadPath", "TlogReader", "datagram_reader", "hot_decoders", "hot_values", "is_tlog",
           "open_connection", "read_path"]
