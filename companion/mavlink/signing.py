"""MAVLink 2 message signing: the key, signing outgoing packets, verifying incoming ones.

Owns: the 32-byte secret key and how it is read from a file (a passphrase whose SHA-256 is the
key, as MAVProxy's ``signing setup PASSPHRASE`` and QGroundControl derive it, or 64 hex digits);
the outgoing signature block (link id, 48-bit timestamp, 6-byte signature) and the outgoing
timestamp's rule (never backwards, also across a restart, through an optional state file); the
incoming rules (signature, per-stream replay, the one-minute window, the unsigned exceptions)
and their counters. Spec: https://mavlink.io/en/guide/message_signing.html.

Must not touch: sockets, message decoding or semantics (the dialect's job), anything that logs
or prints: the key and the passphrase never leave this module in a message, an error or a repr.
Pure logic apart from the two files it is pointed at (the key file, read once; the timestamp
state file). Imports nothing of pymavlink: packet boundaries come from
:mod:`companion.mavlink.framer`; tests/unit/test_signing.py checks the bytes against pymavlink.

Wire layout of the 13 bytes after a signed packet's CRC (the 0x01 incompat flag set)::

    link_id(1) timestamp(6, little-endian, 10 µs units since 2015-01-01 00:00 GMT) signature(6)
    signature = SHA-256(key + header + payload + CRC + link_id + timestamp)[:6]

Why the stream table is written only after the signature holds: pymavlink's ``check_signature``
records a stream's timestamp before it checks the signature, so one forged frame with a
far-future timestamp makes every genuine frame of that (link id, system, component) stream look
replayed until the real clock catches up. Here a frame that does not carry a valid signature
changes no state.
"""

from __future__ import annotations

import enum
import hashlib
import hmac
import os
import struct
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Protocol

from companion.mavlink.framer import (
    CHECKSUM_LEN,
    INCOMPAT_SIGNED,
    MIN_V2_PACKET_LEN,
    SIGNATURE_LEN,
    STX_V2,
    V2_HEADER_LEN,
    Packet,
    iter_packets,
    packet_at,
)

KEY_LEN_BYTES = 32
KEY_HEX_DIGITS = 2 * KEY_LEN_BYTES
LINK_ID_LEN = 1
TIMESTAMP_LEN = 6
SIG_LEN = SIGNATURE_LEN - LINK_ID_LEN - TIMESTAMP_LEN  # the 6-byte truncated SHA-256
TIMESTAMP_LIMIT_10US = 1 << (8 * TIMESTAMP_LEN)  # the 48-bit field: first value that does not fit
#: 2015-01-01 00:00:00 GMT, the signing epoch, in Unix time
SIGNING_EPOCH_UNIX_S = 1_420_070_400
NS_PER_TIMESTAMP_UNIT = 10_000  # one timestamp unit (10 µs) in ns
TIMESTAMP_UNITS_PER_S = 1_000_000_000 // NS_PER_TIMESTAMP_UNIT
#: The spec's window: a stream's timestamp may lag the receiver's clock by at most one minute
#: ("not more than 6 million (one minute) behind the current timestamp").
REPLAY_WINDOW_10US = 60 * TIMESTAMP_UNITS_PER_S
#: How far ahead of the last timestamp used the state file is written (see :class:`Signer`): one
#: synchronous write per this much timestamp progress, i.e. about once a minute.
STATE_RESERVE_10US = 60 * TIMESTAMP_UNITS_PER_S
MSG_ID_RADIO_STATUS = 109  # common.xml; ArduPilot takes it unsigned (a radio modem cannot sign)
#: Message ids accepted without a valid signature, as ArduPilot's GCS_Signing accepts them.
UNSIGNED_ALLOWED_IDS: frozenset[int] = frozenset({MSG_ID_RADIO_STATUS})

_LINK_ID_AND_TIMESTAMP = struct.Struct("<BQ")  # packed to 9 bytes, the first 7 used
_BLOCK_HEAD_LEN = LINK_ID_LEN + TIMESTAMP_LEN
_TIMESTAMP = struct.Struct("<IH")  # the 48-bit timestamp as its low 32 and high 16 bits


class SigningError(ValueError):
    """Base of this module's errors; never carries the key or the passphrase."""


class KeyFileError(SigningError):
    """The key file is missing, unreadable, empty or not a usable key; names the file only."""

    def __init__(self, path: Path, reason: str) -> None:
        super().__init__(f"signing key file {path}: {reason}")
        self.path = path
        self.reason = reason


class SigningStateError(SigningError):
    """The signing timestamp state file cannot be read, parsed or written; names the file only."""

    def __init__(self, path: Path, reason: str) -> None:
        super().__init__(f"signing timestamp file {path}: {reason}")
        self.path = path
        self.reason = reason


class PacketError(SigningError):
    """:meth:`Signer.sign` was given something other than one whole unsigned MAVLink 2 packet."""


class SigningKey(bytes):
    """The 32-byte secret. A ``bytes`` (hashlib and comparisons take it as is) whose ``repr`` and
    ``str`` hide the value, so a log line, an f-string or a traceback's locals cannot show it."""

    def __new__(cls, secret: bytes) -> SigningKey:
        if len(secret) != KEY_LEN_BYTES:
            raise SigningError(f"a signing key is {KEY_LEN_BYTES} bytes, got {len(secret)}")
        return super().__new__(cls, secret)

    def __repr__(self) -> str:
        return f"SigningKey(<{KEY_LEN_BYTES} bytes hidden>)"

    __str__ = __repr__


def key_from_passphrase(passphrase: str) -> SigningKey:
    """SHA-256 of the passphrase's bytes: MAVProxy's ``signing setup`` (ASCII) and QGroundControl
    (UTF-8) derive the key so; an ASCII passphrase gives the same key in all three."""
    return SigningKey(hashlib.sha256(passphrase.encode("utf-8")).digest())


def key_from_text(text: str) -> SigningKey:
    """A key file's text: exactly 64 hex digits are the key itself, anything else a passphrase.
    Surrounding whitespace (an editor's newline) is not part of either."""
    s = text.strip()
    if not s:
        raise SigningError("empty passphrase")
    if len(s) == KEY_HEX_DIGITS:
        try:
            return SigningKey(bytes.fromhex(s))
        except ValueError:
            pass  # 64 characters but not hex: a passphrase
    return key_from_passphrase(s)


def load_key(path: str | Path) -> SigningKey:
    """The key in ``path`` (see :func:`key_from_text`); :class:`KeyFileError` naming the file for a
    missing, unreadable, empty, non-UTF-8 or all-zero one (ArduPilot takes an all-zero key as
    "signing off")."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except FileNotFoundError:
        raise KeyFileError(p, "does not exist") from None
    except IsADirectoryError:
        raise KeyFileError(p, "is a directory") from None
    except OSError as exc:
        raise KeyFileError(p, f"cannot be read ({exc.strerror or type(exc).__name__})") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        # ``from None``: the decode error holds the file's bytes
        raise KeyFileError(p, "is not UTF-8 text") from None
    if not text.strip():
        raise KeyFileError(p, "is empty")
    key = key_from_text(text)
    if not any(key):
        raise KeyFileError(p, "holds the all-zero key, which means signing off")
    return key


def timestamp_10us(unix_ns: int) -> int:
    """Unix time in ns as a signing timestamp (10 µs units since 2015-01-01 00:00 GMT)."""
    return max(0, unix_ns // NS_PER_TIMESTAMP_UNIT - SIGNING_EPOCH_UNIX_S * TIMESTAMP_UNITS_PER_S)


def _crc_step(crc: int, byte: int) -> int:
    """One byte of CRC-16/MCRF4XX (X.25), MAVLink's checksum."""
    tmp = (byte ^ crc) & 0xFF
    tmp = (tmp ^ (tmp << 4)) & 0xFF
    return ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF


def _signed_flag_crc_deltas() -> tuple[int, ...]:
    """Per payload length, what setting the SIGNED incompat bit does to a packet's CRC.

    The CRC runs over ``len incompat compat seq sysid compid msgid(3) payload CRC_EXTRA`` and is
    linear over GF(2) for a given length, so flipping one bit changes it by the CRC (seeded with
    0) of that bit alone followed by as many zero bytes as follow it. This lets :meth:`Signer.sign`
    take the packet pymavlink packed, unsigned, without knowing its message's CRC_EXTRA."""
    crc = _crc_step(_crc_step(0, 0), INCOMPAT_SIGNED)  # the len byte (no bit), then the flag
    for _ in range(V2_HEADER_LEN - 3):  # compat .. msgid after the flag
        crc = _crc_step(crc, 0)
    out = []
    for _ in range(256):  # payload lengths 0..255, each followed by CRC_EXTRA
        out.append(_crc_step(crc, 0))
        crc = _crc_step(crc, 0)
    return tuple(out)


_SIGNED_FLAG_CRC_DELTA = _signed_flag_crc_deltas()


class TimestampStore(Protocol):
    """Where a :class:`Signer` keeps the bound on the timestamps it has used."""

    def load(self) -> int | None: ...

    def save(self, timestamp_10us: int) -> None: ...


class TimestampFile:
    """A text file holding one integer (10 µs units since the signing epoch), replaced atomically:
    written to a temporary file beside it, fsynced, renamed over it and the directory fsynced,
    so a crash leaves the old value or the new one, never a torn or empty file."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)

    def load(self) -> int | None:
        """The stored value, None when the file does not exist (first use)."""
        try:
            text = self.path.read_text(encoding="ascii")
        except FileNotFoundError:
            return None
        except (OSError, UnicodeDecodeError) as exc:
            raise SigningStateError(self.path, f"cannot be read ({type(exc).__name__})") from None
        try:
            value = int(text.strip())
        except ValueError:
            raise SigningStateError(self.path, "does not hold an integer timestamp") from None
        if not 0 <= value < TIMESTAMP_LIMIT_10US:
            raise SigningStateError(self.path, "holds a timestamp outside 48 bits")
        return value

    def save(self, timestamp_10us: int) -> None:
        tmp = self.path.with_name(self.path.name + ".tmp")
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
            try:
                os.write(fd, f"{timestamp_10us}\n".encode("ascii"))
                os.fsync(fd)
            finally:
                os.close(fd)
            os.replace(tmp, self.path)
            dir_fd = os.open(self.path.parent, os.O_RDONLY)
            try:
                os.fsync(dir_fd)
            finally:
                os.close(dir_fd)
        except OSError as exc:
            raise SigningStateError(self.path, f"cannot be written ({exc.strerror or type(exc).__name__})"
                                    ) from None


class Signer:
    """Signs outgoing MAVLink 2 packets for one link.

    Timestamp of each packet: ``max(clock, previous + 1)``, so it never goes backwards when the
    wall clock does, and stays unique per packet. With a ``store``, it also never goes backwards
    across a restart or a crash: the store holds a bound that no timestamp used so far exceeds
    (written synchronously before the first timestamp above the previous bound is used, then
    ``reserve_10us`` ahead), and a restarted signer starts past it. That is ArduPilot's rule
    (resume past the stored value) with the bound written ahead instead of behind, so it holds
    however fast the packets go. ``clock_unix_ns`` is injected for tests (default the wall clock).
    """

    def __init__(self, key: bytes, link_id: int, *, clock_unix_ns: Callable[[], int] = time.time_ns,
                 store: TimestampStore | None = None, reserve_10us: int = STATE_RESERVE_10US) -> None:
        if not 0 <= link_id <= 0xFF:
            raise SigningError(f"link id {link_id} is not one byte")
        if reserve_10us < 1:
            raise SigningError("reserve_10us must be at least 1")
        self._key = SigningKey(bytes(key))
        self.link_id = link_id
        self._clock_unix_ns = clock_unix_ns
        self._store = store
        self._reserve_10us = reserve_10us
        stored = store.load() if store is not None else None
        # the last timestamp used (or the stored bound: the next one is above it)
        self._last_10us = stored if stored is not None else -1
        self._reserved_10us = stored if stored is not None else -1
        self.signed = 0

    def __repr__(self) -> str:
        return f"Signer(link_id={self.link_id}, last_timestamp_10us={self._last_10us})"

    @property
    def last_timestamp_10us(self) -> int:
        """The last timestamp used (-1 before the first; the stored bound after a restart)."""
        return self._last_10us

    def advance_to(self, timestamp_10us: int) -> None:
        """Make the next timestamp larger than ``timestamp_10us`` (never moves back). For the
        spec's rule that a system follows a newer timestamp it accepted from a peer, or the
        initial timestamp of SETUP_SIGNING."""
        if not 0 <= timestamp_10us < TIMESTAMP_LIMIT_10US:
            raise SigningError("timestamp outside 48 bits")
        self._last_10us = max(self._last_10us, timestamp_10us)

    def next_timestamp_10us(self) -> int:
        """The timestamp for the next packet (consumed: each call returns a larger one)."""
        ts = max(timestamp_10us(self._clock_unix_ns()), self._last_10us + 1)
        if ts >= TIMESTAMP_LIMIT_10US:
            raise SigningError("signing timestamp overflowed 48 bits")
        if ts > self._reserved_10us and self._store is not None:
            reserved = min(ts + self._reserve_10us, TIMESTAMP_LIMIT_10US - 1)
            self._store.save(reserved)
            self._reserved_10us = reserved
        self._last_10us = ts
        return ts

    def sign(self, packet: bytes | bytearray | memoryview) -> bytes:
        """The signed form of one whole unsigned MAVLink 2 packet (as pymavlink's ``pack`` returns
        it with signing off): SIGNED flag set, CRC adjusted for it, signature block appended.
        :class:`PacketError` for anything else (a MAVLink 1 packet cannot be signed)."""
        n = len(packet)
        if n < MIN_V2_PACKET_LEN or packet[0] != STX_V2:
            raise PacketError("not a MAVLink 2 packet")
        mlen, incompat = packet[1], packet[2]
        if incompat & INCOMPAT_SIGNED:
            raise PacketError("packet is already signed")
        if n != MIN_V2_PACKET_LEN + mlen:
            raise PacketError(f"packet of {n} bytes, its header says {MIN_V2_PACKET_LEN + mlen}")
        crc_at = n - CHECKSUM_LEN
        crc = (packet[crc_at] | (packet[crc_at + 1] << 8)) ^ _SIGNED_FLAG_CRC_DELTA[mlen]
        out = bytearray(packet)
        out[2] = incompat | INCOMPAT_SIGNED
        out[crc_at] = crc & 0xFF
        out[crc_at + 1] = crc >> 8
        out += _LINK_ID_AND_TIMESTAMP.pack(self.link_id, self.next_timestamp_10us())[:_BLOCK_HEAD_LEN]
        out += hashlib.sha256(self._key + out).digest()[:SIG_LEN]
        self.signed += 1
        return bytes(out)


class Verdict(enum.Enum):
    """What :class:`Verifier` decided about one packet; only ACCEPTED and UNSIGNED_ALLOWED pass."""

    ACCEPTED = "accepted"
    UNSIGNED_ALLOWED = "unsigned_allowed"  # RADIO_STATUS, signed or not
    UNSIGNED = "unsigned"
    BAD_SIGNATURE = "bad_signature"
    REPLAYED = "replayed"  # timestamp not newer than the stream's last accepted one
    TOO_OLD = "too_old"  # timestamp more than the window behind the verifier's clock
    MALFORMED = "malformed"  # does not frame as one whole packet (a cut signature, garbage)

    @property
    def accepted(self) -> bool:
        return self in (Verdict.ACCEPTED, Verdict.UNSIGNED_ALLOWED)


@dataclass(slots=True)
class VerifierStats:
    """Packets per verdict since the verifier was made."""

    accepted: int = 0
    unsigned_allowed: int = 0
    unsigned: int = 0
    bad_signature: int = 0
    replayed: int = 0
    too_old: int = 0
    malformed: int = 0

    @property
    def dropped(self) -> int:
        return self.unsigned + self.bad_signature + self.replayed + self.too_old + self.malformed

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


class Verifier:
    """Checks incoming packets for one link (one key, one stream table).

    A signed packet is accepted only if, in this order (a packet failing several is counted
    under the first):

    1. its timestamp is newer than the last accepted one of its (system id, component id, link
       id) stream, else REPLAYED;
    2. its timestamp is not more than ``window_10us`` (the spec's one minute) behind this
       verifier's clock, else TOO_OLD. The spec asks this of a stream's first packet only; here
       every packet is held to it, so a packet recorded long ago stays rejected even when its
       stream's entry is gone (a restarted receiver) — a genuine sender is affected only if its
       clock falls more than a minute behind ours;
    3. its signature holds for the key, else BAD_SIGNATURE.

    Only then is the stream's timestamp recorded. Unsigned packets are UNSIGNED, except the ids
    in ``unsigned_allowed_ids`` (RADIO_STATUS), which pass signed or not and never touch the
    stream table. CRCs are not checked here: the decoder does, and a valid signature covers the
    CRC bytes anyway. Never raises on the bytes it is given.
    """

    def __init__(self, key: bytes, *, clock_unix_ns: Callable[[], int] = time.time_ns,
                 window_10us: int = REPLAY_WINDOW_10US,
                 unsigned_allowed_ids: frozenset[int] = UNSIGNED_ALLOWED_IDS) -> None:
        self._key = SigningKey(bytes(key))
        self._clock_unix_ns = clock_unix_ns
        self.window_10us = window_10us
        self.unsigned_allowed_ids = unsigned_allowed_ids
        #: (system id, component id, link id) → last accepted timestamp (10 µs units)
        self.stream_timestamps_10us: dict[tuple[int, int, int], int] = {}
        self.stats = VerifierStats()

    def __repr__(self) -> str:
        return f"Verifier(streams={len(self.stream_timestamps_10us)}, stats={self.stats})"

    def check(self, buf: bytes | bytearray | memoryview, p: Packet) -> Verdict:
        """The verdict on the framed packet ``buf[p.start:p.end]`` (counted in :attr:`stats`)."""
        msg_id, sysid, compid, start, end, signed = p
        stats = self.stats
        if msg_id in self.unsigned_allowed_ids:
            stats.unsigned_allowed += 1
            return Verdict.UNSIGNED_ALLOWED
        if not signed:
            stats.unsigned += 1
            return Verdict.UNSIGNED
        sig_at = end - SIG_LEN
        link_at = sig_at - _BLOCK_HEAD_LEN
        if end > len(buf) or link_at < start + MIN_V2_PACKET_LEN:
            stats.malformed += 1
            return Verdict.MALFORMED
        ts_low, ts_high = _TIMESTAMP.unpack_from(buf, link_at + LINK_ID_LEN)
        ts = ts_low | (ts_high << 32)
        stream = (sysid, compid, buf[link_at])
        last = self.stream_timestamps_10us.get(stream)
        if last is not None and ts <= last:
            stats.replayed += 1
            return Verdict.REPLAYED
        if ts + self.window_10us < timestamp_10us(self._clock_unix_ns()):
            stats.too_old += 1
            return Verdict.TOO_OLD
        # bytes + any buffer is bytes; compare_digest takes any buffer: no copies for a memoryview
        expected = hashlib.sha256(self._key + buf[start:sig_at]).digest()[:SIG_LEN]
        if not hmac.compare_digest(expected, buf[sig_at:end]):
            stats.bad_signature += 1
            return Verdict.BAD_SIGNATURE
        self.stream_timestamps_10us[stream] = ts
        stats.accepted += 1
        return Verdict.ACCEPTED

    def check_packet(self, packet: bytes | bytearray | memoryview) -> Verdict:
        """The verdict on bytes that should be exactly one packet (MALFORMED otherwise)."""
        p = packet_at(packet, 0)
        if p is None or p.end != len(packet):
            self.stats.malformed += 1
            return Verdict.MALFORMED
        return self.check(packet, p)

    def accepted_packets(self, datagram: bytes | bytearray | memoryview) -> Iterator[Packet]:
        """The packets of a datagram (whole packets back to back) that pass, in order; the rest
        are counted, and so is an unframed tail (one MALFORMED per datagram)."""
        end = 0
        for p in iter_packets(datagram):
            end = p.end
            if self.check(datagram, p).accepted:
                yield p
        if end < len(datagram):
            self.stats.malformed += 1


__all__ = [
    "KEY_HEX_DIGITS", "KEY_LEN_BYTES", "MSG_ID_RADIO_STATUS", "REPLAY_WINDOW_10US", "SIGNING_EPOCH_UNIX_S",
    "STATE_RESERVE_10US", "TIMESTAMP_LIMIT_10US", "UNSIGNED_ALLOWED_IDS", "KeyFileError", "PacketError",
    "Signer", "SigningError", "SigningKey", "SigningStateError", "TimestampFile", "TimestampStore",
    "Verdict", "Verifier", "VerifierStats", "key_from_passphrase", "key_from_text", "load_key",
    "timestamp_10us",
]
