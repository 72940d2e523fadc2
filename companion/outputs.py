"""The companion's output files: events (JSON Lines), trace (CSV) and the MAVLink telemetry log.

Owns: file formats and flushing. Must not touch: sockets, clocks or decisions; the caller passes
the times (autopilot ``t_boot_ms`` for content, its wall clock for the tlog's record stamps and
for the flush schedule).

- Events: one JSON object per line; every object has ``t_boot_ms`` (autopilot time, int) and
  ``type``; the other keys per type are in docs/companion.md ("Events") and in
  :data:`EVENT_FIELDS`, which :meth:`EventWriter.write` enforces.
- Trace: one CSV row per sample; the header is built from the channel and rotor counts.
- Tlog: each message is an 8-byte big-endian timestamp in µs since the Unix epoch followed by the
  raw MAVLink packet, as MAVProxy writes (pymavlink's ``mavlink_connection(path)`` reads it). The
  low 2 bits of the stamp carry no meaning here (MAVProxy keeps them for a link id).

Flushing: events are flushed on every write (they are rare and the most valuable); the trace
and the tlog are flushed when :meth:`Outputs.tick` is called at least ``flush_period_s``
(:data:`FLUSH_PERIOD_S`, 0.5 s of the link's clock) after the last flush, so a killed companion
loses at most about the last half second of them; between flushes the tlog gathers whole blocks
(:data:`TLOG_BLOCK_BYTES`) before it writes.
"""

from __future__ import annotations

import csv
import json
import math
import struct
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import IO, Any

#: Required keys per event type (beyond ``t_boot_ms`` and ``type``).
EVENT_FIELDS: dict[str, tuple[str, ...]] = {
    "start": ("vehicle", "master", "dry_run"),
    "link": ("state",),
    "stream": ("message", "status"),
    "gap": ("gap_ms",),
    "reboot": (),
    "capabilities": ("adapter", "capabilities"),
    "adapter": ("adapter", "text"),
    "detection": ("channel",),
    "isolation": ("rotor", "magnitude", "unit"),
    "rotor_lost": ("rotor", "source"),
    "severity": ("level", "channel"),
    "strategy": ("strategy",),
    "parking": ("phase",),
    "action": ("name",),
    "command_failed": ("name", "result"),
    "command": ("name",),
    "ack": ("name", "result"),
    "statustext": ("severity", "text"),
    "stop": ("reason",),
    "motor_model": ("autopilot", "sources"),
    "calibration": ("state", "scale", "segment_s", "residual_std", "accepted"),
    "resume": ("strategy", "u_offset", "effectiveness", "f_hat"),
}

SEVERITY_LEVELS = ("NA", "PFTA", "AFTA", "PARKING", "ROTOR_LOST")


class OutputError(ValueError):
    """An event does not follow the documented schema (a programming error, caught in tests)."""


def _clean(v: Any) -> Any:
    """JSON has no NaN/inf: write them as null so every line stays parseable."""
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_clean(x) for x in v]
    return v


class EventWriter:
    def __init__(self, path: str | Path) -> None:
        self._fh: IO[str] = open(path, "w", encoding="utf-8")  # noqa: SIM115 (closed in close())
        self.count = 0

    def write(self, t_boot_ms: int, type_: str, **fields: Any) -> dict[str, Any]:
        required = EVENT_FIELDS.get(type_)
        if required is None:
            raise OutputError(f"unknown event type {type_!r}")
        missing = [k for k in required if k not in fields]
        if missing:
            raise OutputError(f"event {type_!r} lacks {', '.join(missing)}")
        if type_ == "severity" and fields["level"] not in SEVERITY_LEVELS:
            raise OutputError(f"severity level {fields['level']!r} not one of {SEVERITY_LEVELS}")
        obj: dict[str, Any] = {"t_boot_ms": int(t_boot_ms), "type": type_}
        obj.update(_clean(fields))
        self._fh.write(json.dumps(obj, separators=(",", ":")) + "\n")
        self._fh.flush()
        self.count += 1
        return obj

    def close(self) -> None:
        self._fh.close()


def trace_header(channels: Sequence[str], n_rotors: int) -> list[str]:
    cols = ["t_boot_ms", "t_s"]
    cols += [f"residual_{c}" for c in channels]
    cols += ["residual_norm", "detected"]
    cols += [f"f_hat_{c}" for c in channels]
    cols += [f"f_hat_rotor{i + 1}_omega_sq" for i in range(n_rotors)]
    cols += [f"effectiveness_rotor{i + 1}" for i in range(n_rotors)]
    cols += ["isolated_rotor", "severity", "strategy", "parking_phase"]
    return cols


#: How the fast path of :class:`TraceWriter` writes a cell of each type, as ``csv.writer`` with
#: the floats at ``.6g`` does (``%.6g`` and ``format(v, ".6g")`` are one conversion; ``%d`` of an
#: ``int`` is its ``str``; a string is written as is when ``csv`` would not quote it).
_CELL_FORMAT = {float: "%.6g", int: "%d", str: "%s"}
#: Characters that make ``csv.writer`` (its defaults: QUOTE_MINIMAL, ``,``, ``"``, ``\r\n``)
#: quote a cell
_CSV_SPECIAL = frozenset(',"\r\n')
#: ``csv.writer``'s default line terminator
_CSV_LINE_END = "\r\n"
#: The most rows :class:`TraceWriter` keeps before it formats them without a flush: a flush
#: period of a 100 Hz stream is 50; a faster stream (or a caller that never flushes) formats
#: this many at a time, a bounded piece of work (~0.5 ms) in one sample's wake
TRACE_BATCH_ROWS = 64


class TraceWriter:
    """CSV trace, one row per processed sample; floats written with 6 significant digits.

    A row is one ``%`` format per row (its cells' types pick the format, cached) rather than the
    csv module's per-cell conversion: byte for byte the same text (tests/unit/test_outputs.py);
    a row with a cell of any other type (None, bool, numpy scalars) or a string ``csv`` would
    quote takes ``csv.writer`` itself.

    :meth:`write` only keeps the row; the rows become text together, at :meth:`flush` (or once
    :data:`TRACE_BATCH_ROWS` are kept): a live sample's wake then touches none of the formatting,
    and the file holds the same bytes at every flush as if each row were written at once (the
    text file buffers them until a flush anyway). A row must not change after it is written."""

    def __init__(self, path: str | Path, channels: Sequence[str], n_rotors: int) -> None:
        self._fh: IO[str] = open(path, "w", newline="", encoding="utf-8")  # noqa: SIM115
        self._w = csv.writer(self._fh)
        self.header = trace_header(channels, n_rotors)
        self._w.writerow(self.header)
        self._width = len(self.header)
        self.rows = 0
        #: per tuple of cell types: the row's format and where its strings are (None: no fast path)
        self._formats: dict[tuple[type, ...], tuple[str, tuple[int, ...]] | None] = {}
        #: strings seen that csv writes unquoted
        self._plain: set[str] = set()
        #: rows written since the last flush, not yet text
        self._pending: list[Sequence[Any]] = []

    def write(self, row: Sequence[Any]) -> None:
        if len(row) != self._width:
            raise OutputError(f"trace row has {len(row)} columns, header has {self._width}")
        self.rows += 1
        pending = self._pending
        pending.append(row)
        if len(pending) >= TRACE_BATCH_ROWS:
            self._format_pending()

    def _format_pending(self) -> None:
        """The kept rows as text, in order, to the file (its buffer)."""
        rows = self._pending
        if not rows:
            return
        self._pending = []
        fh, formats, plain = self._fh, self._formats, self._plain
        texts: list[str] = []
        for row in rows:
            types = tuple(map(type, row))
            if types not in formats:
                formats[types] = self._row_format(types)
            fast = formats[types]
            if fast is not None:
                fmt, str_at = fast
                cells = [row[k] for k in str_at]
                if plain.issuperset(cells) or all(map(self._is_plain, cells)):
                    texts.append(fmt % tuple(row))
                    continue
            if texts:  # csv.writer writes to the file itself: what came before goes first
                fh.write("".join(texts))
                texts.clear()
            self._w.writerow([f"{v:.6g}" if isinstance(v, float) else v for v in row])
        if texts:
            fh.write("".join(texts))

    @staticmethod
    def _row_format(types: tuple[type, ...]) -> tuple[str, tuple[int, ...]] | None:
        if not all(t in _CELL_FORMAT for t in types):
            return None
        return (",".join(_CELL_FORMAT[t] for t in types) + _CSV_LINE_END,
                tuple(k for k, t in enumerate(types) if t is str))

    def _is_plain(self, text: str) -> bool:
        if not text or not _CSV_SPECIAL.isdisjoint(text):
            return False  # csv quotes it (an empty cell only alone in its row; such rows are rare)
        self._plain.add(text)
        return True

    def flush(self) -> None:
        self._format_pending()
        self._fh.flush()

    def close(self) -> None:
        self._format_pending()
        self._fh.close()


#: How often the trace and the tlog reach the file at least [s of the link's clock]: what a
#: killed companion may lose of them
FLUSH_PERIOD_S = 0.5
_STAMP = struct.Struct(">Q")
_pack_stamp = _STAMP.pack
#: µs in a second (a record's stamp unit)
_US_PER_S = 1.0e6
#: The stamp's low bits that carry no meaning here (module docstring)
_STAMP_CLEAR = ~3
#: The tlog's records gather in memory and go to the file in blocks of this many bytes (one write
#: call per ~200 of the project SITL's datagrams, as MAVProxy's buffered log writes); a flush
#: (:meth:`Outputs.tick`, every ``flush_period_s``) writes what has gathered, so a killed companion
#: loses at most that interval of its tlog.
TLOG_BLOCK_BYTES = 1 << 16


def stamp_us(wall_time_s: float) -> int:
    """A record's stamp: µs since the Unix epoch, its low 2 bits clear (module docstring)."""
    return int(wall_time_s * _US_PER_S) & _STAMP_CLEAR


def _stamp(wall_time_s: float) -> bytes:
    return _pack_stamp(stamp_us(wall_time_s))


class TlogWriter:
    """MAVProxy-format telemetry log of everything received and sent, written in blocks of
    :data:`TLOG_BLOCK_BYTES`."""

    def __init__(self, path: str | Path) -> None:
        self._fh: IO[bytes] = open(path, "wb", buffering=TLOG_BLOCK_BYTES)  # noqa: SIM115
        self.count = 0

    def write(self, packet: bytes, wall_time_s: float) -> None:
        self._fh.write(_stamp(wall_time_s) + packet)
        self.count += 1

    def write_packets(self, packets: Sequence[bytes], wall_time_s: float) -> None:
        """Packets received together (one datagram): a record each, all at one stamp, in one
        write; the same bytes as :meth:`write` of each in turn."""
        stamp = _stamp(wall_time_s)
        self._fh.write(stamp + stamp.join(packets))
        self.count += len(packets)

    stamp_us = staticmethod(stamp_us)

    def write_block(self, records: Any, count: int) -> None:
        """``count`` whole records already stamped and joined (a bytes-like block, as the
        steady link path builds them)."""
        self._fh.write(records)
        self.count += count

    def flush(self) -> None:
        self._fh.flush()

    def close(self) -> None:
        self._fh.close()


class Outputs:
    """The optional output files together, with one flush schedule."""

    def __init__(
        self,
        events: str | Path | None = None,
        trace: str | Path | None = None,
        tlog: str | Path | None = None,
        *,
        channels: Sequence[str] = ("thrust", "roll", "pitch", "yaw"),
        n_rotors: int = 4,
        flush_period_s: float = FLUSH_PERIOD_S,
    ) -> None:
        self.events = EventWriter(events) if events else None
        self.trace = TraceWriter(trace, channels, n_rotors) if trace else None
        self.tlog = TlogWriter(tlog) if tlog else None
        self.flush_period_s = flush_period_s
        #: When (the caller's clock) :meth:`tick` next flushes
        self.next_flush_s = -math.inf
        #: Every event written (or that would have been, without --events): tests and the app read it.
        self.event_log: list[dict[str, Any]] = []
        #: Called with each event object as written (the app forwards them to zenoh).
        self.on_event: Callable[[dict[str, Any]], Any] | None = None

    def event(self, t_boot_ms: int, type_: str, **fields: Any) -> None:
        if self.events is not None:
            obj = self.events.write(t_boot_ms, type_, **fields)
        else:
            obj = {"t_boot_ms": int(t_boot_ms), "type": type_, **_clean(fields)}
        self.event_log.append(obj)
        if self.on_event is not None:
            self.on_event(obj)

    def tick(self, now_s: float) -> None:
        if now_s >= self.next_flush_s:
            self.next_flush_s = now_s + self.flush_period_s
            self.flush()

    def flush(self) -> None:
        if self.trace is not None:
            self.trace.flush()
        if self.tlog is not None:
            self.tlog.flush()

    def close(self) -> None:
        for w in (self.events, self.trace, self.tlog):
            if w is not None:
                w.close()
