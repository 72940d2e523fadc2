"""The SITL's links: one pymavlink connection per link used as a byte transport, with its own dialect.

Owns: opening a link from a connection string, reading it (a bounded number of datagrams or
reads, each UDP datagram parsed on its own so a truncated frame never swallows the next),
writing to it (the hot messages through :mod:`sitl.packer`, the rest by pymavlink; a batch of
packets, such as a frame, in one write), and its
per-link state: a parser and an encoder of the project dialect (common.xml
included, bound per connection by :mod:`companion.mavlink.connection`, as the companion's link
binds its own) with their own sequence numbers, as ArduPilot keeps one per channel; the systems seen
on it (for routing), its stream schedule, its pending parameter list and the bad-input counts;
MAVLink 2 signing of the link (:class:`LinkSigning`: one Signer and one Verifier of
:mod:`companion.mavlink.signing` per link, every packet sent signed, only verified packets decoded)
and whether the link is marked secure (the one where SETUP_SIGNING is obeyed). The pymavlink
connection's own ``conn.mav`` is not used and pymavlink's own signing stays off. Must not touch:
what messages mean, routing decisions, pacing (:mod:`sitl.endpoint` and its parts own those); the
key (it lives in the Signer and Verifier, which never show it).
"""

from __future__ import annotations

import socket
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from companion.mavlink.connection import new_parser, open_connection
from companion.mavlink.dialect import mavftc
from companion.mavlink.framer import iter_packets
from companion.mavlink.signing import UNSIGNED_ALLOWED_IDS, Signer, TimestampStore, Verifier
from sitl.packer import HOT_PACKERS, Packed

if TYPE_CHECKING:
    from sitl.frame_kernel import FramePacker
    from sitl.telemetry import StreamScheduler

#: bytes asked of a stream (TCP, serial) transport per read
STREAM_READ_BYTES = 4096
#: a batch of packets goes out in writes of at most this many bytes: the UDP payload of an
#: Ethernet MTU (1500 - 20 IPv4 header - 8 UDP header), so no datagram of ours is fragmented
BATCH_MAX_BYTES = 1472
#: the MAVLink sequence number is one byte
SEQ_MODULO = 256


#: the suffix of a ``--out`` connection string that marks the link secure (SETUP_SIGNING obeyed)
SECURE_SUFFIX = ",secure"
#: on a secure link SETUP_SIGNING is taken unsigned too: it is how a key gets there first
SECURE_UNSIGNED_IDS = UNSIGNED_ALLOWED_IDS | {mavftc.MAVLINK_MSG_ID_SETUP_SIGNING}


class EndpointError(ValueError):
    """A link or endpoint configuration that cannot work (bad connection string, bad rate)."""


def split_secure(url: str) -> tuple[str, bool]:
    """``CONN,secure`` → (CONN, True); anything else → (url, False)."""
    if url.endswith(SECURE_SUFFIX):
        return url[: -len(SECURE_SUFFIX)], True
    return url, False


@dataclass
class LinkSigning:
    """Signing of one link: what is sent is signed, what is received is verified."""

    signer: Signer
    verifier: Verifier

    @classmethod
    def with_key(cls, key: bytes, link_id: int, secure: bool,
                 store: TimestampStore | None = None) -> LinkSigning:
        allowed = SECURE_UNSIGNED_IDS if secure else UNSIGNED_ALLOWED_IDS
        return cls(Signer(key, link_id, store=store), Verifier(key, unsigned_allowed_ids=allowed))


def _reset_parser(p: Any) -> int:
    """Drop what a datagram left in the parser; returns the number of bytes dropped (truncation)."""
    left = len(p.buf) - p.buf_index
    p.buf = bytearray()
    p.buf_index = 0
    p.expected_length = mavftc.HEADER_LEN_V1 + 2  # what a fresh parser waits for: a v1 header and CRC
    p.have_prefix_error = False
    return left


@dataclass
class LinkStats:
    rx_bytes: int = 0
    rx_msgs: int = 0
    tx_msgs: int = 0
    bad_frames: int = 0
    unknown_ids: int = 0
    truncated: int = 0
    invalid: int = 0
    for_others: int = 0
    routed_out: int = 0
    #: polls that ended at their time budget with input possibly left in the socket
    budget_hits: int = 0
    #: whole packets dropped by their message id before any decoding (not ours to handle)
    dropped_unread: int = 0


class Link:
    """One pymavlink connection used as a byte transport, with its own parser and encoder."""

    def __init__(self, url: str, sysid: int, compid: int, *, secure: bool = False,
                 signing: LinkSigning | None = None) -> None:
        from pymavlink import mavutil

        self.url = url
        self.secure = secure
        self.signing = signing
        try:
            self.conn = open_connection(url, sysid, compid)
        except (OSError, ValueError) as e:
            raise EndpointError(f"cannot open link {url!r}: {e}") from e
        self.is_udp = isinstance(self.conn, mavutil.mavudp)
        if signing is not None and not self.is_udp:
            self.conn.close()
            raise EndpointError(f"link {url!r}: signing needs a UDP link (udpin/udpout)")
        self._sock: Any = getattr(self.conn, "port", None)
        self._udp_dest: tuple[str, int] | None = None
        if self.is_udp and not self.conn.udp_server and not self.conn.broadcast:
            host, port = self.conn.destination_addr
            self._udp_dest = (socket.gethostbyname(host), int(port))
        self.encoder = self.conn.mav
        self.parser = new_parser()
        self.seen: set[tuple[int, int]] = set()
        self.stats = LinkStats()
        self.param_queue: list[str] = []
        #: this link's clients encode integer parameters bytewise (PX4 style); see sitl.param_protocol
        self.param_bytewise = False
        self.streams: StreamScheduler  # set by the Endpoint (rates are per link)
        #: message ids worth decoding on this link (None: every one, e.g. when frames are routed
        #: on to other links); set by the Endpoint, used on datagram links only
        self.wanted: frozenset[int] | None = None
        #: packets held for one write (None: each packet is written at once); see begin_batch
        self._batch: list[bytes | memoryview] | None = None
        self._batch_bytes = 0

    def fileno(self) -> int:
        return int(self.conn.fd)

    def _packet(self, msg: Any) -> bytes:
        """``msg`` (a message, or a :class:`sitl.packer.Packed` payload) packed with this link's
        next sequence number (and signed, with a key)."""
        enc = self.encoder
        if type(msg) is Packed:
            buf = msg.packer.packet(msg.payload, enc.seq, enc.srcSystem, enc.srcComponent)
        else:
            packer = HOT_PACKERS.get(type(msg))
            buf = (packer.pack(msg, enc.seq, enc.srcSystem, enc.srcComponent) if packer is not None
                   else msg.pack(enc))
        enc.seq = (enc.seq + 1) % SEQ_MODULO
        if self.signing is not None:
            buf = self.signing.signer.sign(buf)
        self.stats.tx_msgs += 1
        return buf

    def send(self, msg: Any) -> None:
        self._queue(self._packet(msg))

    def _queue(self, buf: bytes) -> None:
        """One packet out: written at once, or held in the batch (cut at BATCH_MAX_BYTES)."""
        batch = self._batch
        if batch is None:
            self._write(buf)
            return
        if self._batch_bytes + len(buf) > BATCH_MAX_BYTES and batch:
            self._write(b"".join(batch))
            batch.clear()
            self._batch_bytes = 0
        batch.append(buf)
        self._batch_bytes += len(buf)

    def send_frame_run(self, frame: FramePacker, indices: list[int]) -> bool:
        """The frame messages ``indices`` of ``frame``'s sample packed in one compiled call
        (:mod:`sitl.frame_kernel`) with this link's next sequence numbers, and sent as
        :meth:`send` sends each; False (nothing sent) on a signed link or a value the kernel
        leaves to pymavlink's pack."""
        if self.signing is not None:
            return False
        enc = self.encoder
        buf = frame.pack(indices, enc.seq, enc.srcSystem, enc.srcComponent)
        if buf is None:
            return False
        self.send_packed(buf, len(indices), frame)
        return True

    def send_packed(self, buf: bytes | memoryview, k: int, frame: FramePacker) -> None:
        """``k`` packets packed one after another in ``buf`` (by ``frame``'s kernel, numbered from
        this link's next sequence number on; ``frame.ends(k)`` where each ends), sent as
        :meth:`send` sends each. A view must stay valid until the batch is written."""
        self._count_packets(k)
        batch = self._batch
        if batch is not None and self._batch_bytes + len(buf) <= BATCH_MAX_BYTES:
            batch.append(buf)  # the whole run fits where its packets one by one would go
            self._batch_bytes += len(buf)
            return
        start = 0
        for end in frame.ends(k):
            self._queue(bytes(buf[start:end]))
            start = end

    def send_datagram(self, buf: bytes | memoryview, k: int, frame: FramePacker) -> None:
        """What ``begin_batch(); send_packed(buf, k, frame); end_batch()`` writes, outside a batch:
        the packets as one datagram (or one write) where they fit in BATCH_MAX_BYTES."""
        if self._batch is None and len(buf) <= BATCH_MAX_BYTES:
            self._count_packets(k)
            self._write(buf)
            return
        self.begin_batch()
        self.send_packed(buf, k, frame)
        self.end_batch()

    def _count_packets(self, k: int) -> None:
        """``k`` packets sent: this link's sequence number moves on by as many."""
        enc = self.encoder
        enc.seq = (enc.seq + k) % SEQ_MODULO
        self.stats.tx_msgs += k

    def begin_batch(self) -> None:
        """Hold what is sent until :meth:`end_batch`, then write it at once: one datagram (or
        one write) for a whole frame instead of one per message, cut at BATCH_MAX_BYTES between
        packets. The bytes and their order are what sending one by one writes; a receiver sees
        several MAVLink packets in one datagram, as PX4 and ArduPilot send them. Why: a
        datagram costs a syscall and the loopback's delivery, ~13 µs of CPU each here, the
        largest share of a frame."""
        if self._batch is None:
            self._batch = []
            self._batch_bytes = 0

    def end_batch(self) -> None:
        batch, self._batch = self._batch, None
        if batch:
            self._write(b"".join(batch) if len(batch) > 1 else batch[0])

    def _write(self, buf: bytes | memoryview) -> None:
        try:
            if self._udp_dest is not None:
                # udpout: straight to the socket (mavudp.write re-checks its addressing on every
                # call, which is a visible share of the cost at 500 Hz telemetry)
                self._sock.sendto(buf, self._udp_dest)
            else:
                self.conn.write(buf if isinstance(buf, bytes) else bytes(buf))
        except OSError:
            pass  # a peer that went away must not stop the autopilot; UDP has no delivery anyway

    def write_raw(self, buf: bytes) -> None:
        try:
            self.conn.write(buf)
            self.stats.routed_out += 1
        except OSError:
            pass

    def receive(self, deadline_s: float, clock: Callable[[], float] = time.perf_counter) -> list[Any]:
        """Datagrams / reads until ``clock()`` passes ``deadline_s`` or nothing is left, parsed.

        At least one read is made (input is never starved by a late loop). Bad frames come back
        as BAD_DATA. Whole packets of a datagram whose id is not in :attr:`wanted` are counted
        and dropped unread: framing them costs ~1 µs, decoding ~10-50 µs.
        """
        out: list[Any] = []
        st = self.stats
        while True:
            try:
                data = self.conn.recv(STREAM_READ_BYTES) if not self.is_udp else self.conn.recv()
            except OSError:
                return out  # nothing more to read now: not a budget hit
            if not data:
                return out
            if isinstance(data, str):
                data = data.encode("latin-1")
            st.rx_bytes += len(data)
            if self.signing is not None:
                data = self._verified_part(data, self.signing.verifier)
            elif self.is_udp and self.wanted is not None:
                data = self._wanted_part(data)
            if data:
                out.extend(self.parser.parse_buffer(data) or [])
                if self.is_udp and _reset_parser(self.parser):
                    st.truncated += 1
            if clock() >= deadline_s:
                st.budget_hits += 1
                return out

    def _verified_part(self, data: bytes, verifier: Verifier) -> bytes:
        """The packets of ``data`` whose signature holds (and that are wanted); nothing unframed.

        Unwanted ids are dropped before their signature is checked (a SHA-256 saved); the rest
        are counted by the verifier, an unframed tail as one malformed packet.
        """
        wanted = self.wanted
        keep: list[bytes] = []
        end = 0
        for p in iter_packets(data):
            end = p.end
            if wanted is not None and p.msg_id not in wanted:
                self.stats.dropped_unread += 1
            elif verifier.check(data, p).accepted:
                keep.append(data[p.start:p.end])
        if end < len(data):
            verifier.stats.malformed += 1
        return b"".join(keep)

    def _wanted_part(self, data: bytes) -> bytes:
        """The bytes of ``data`` worth decoding: its wanted packets, and whatever does not frame."""
        wanted = self.wanted
        assert wanted is not None
        keep: list[bytes] = []
        end = 0
        dropped = 0
        for p in iter_packets(data):
            end = p.end
            if p.msg_id in wanted:
                keep.append(data[p.start:p.end])
            else:
                dropped += 1
        if not dropped:
            return data
        self.stats.dropped_unread += dropped
        if end < len(data):
            keep.append(data[end:])  # not a whole packet: the parser says what it is (BAD_DATA)
        return b"".join(keep)

    def close(self) -> None:
        try:
            self.conn.close()
        except OSError:
            pass


__all__ = ["SECURE_SUFFIX", "EndpointError", "Link", "LinkSigning", "LinkStats", "split_secure"]
