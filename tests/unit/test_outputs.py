"""The companion's trace file: its fast row format writes what ``csv.writer`` writes, byte for byte."""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path
from typing import Any

import numpy as np

from companion.outputs import TRACE_BATCH_ROWS, TlogWriter, TraceWriter, trace_header

CHANNELS = ("thrust", "roll", "pitch", "yaw")
N_ROTORS = 4


def csv_text(rows: list[list[Any]]) -> str:
    """The reference: the csv module with the floats at 6 significant digits."""
    buf = io.StringIO(newline="")
    w = csv.writer(buf)
    w.writerow(trace_header(CHANNELS, N_ROTORS))
    for row in rows:
        w.writerow([f"{v:.6g}" if isinstance(v, float) else v for v in row])
    return buf.getvalue()


def row(t_ms: int, x: float, *, rotor: Any = 0, severity: Any = "NA") -> list[Any]:
    floats = [x, -x, x * 1e-7, x * 1e9, 0.0]
    return [t_ms, t_ms / 1000.0, *floats[:4], floats[4], 1, *floats[:4], *floats[:4], *floats[:4],
            rotor, severity, "NONE", "IDLE"]


def test_trace_rows_equal_the_csv_modules_text(tmp_path: Path) -> None:
    specials = [math.nan, math.inf, -math.inf, -0.0, 5e-324, 1.7976931348623157e308, 123456.5, 1234567.0,
                0.1 + 0.2, 1 / 3]
    rows = [row(t, x) for t, x in zip(range(0, 10_000_000_000, 997_000_000), specials, strict=False)]
    rows += [row(2**40, 2.5, rotor=3, severity="PFTA"),
             row(7, 1.0, severity="A,B"),  # csv quotes it: the csv path
             row(8, 1.0, severity='say "x"'),
             row(9, 1.0, severity=""),
             row(10, 1.0, rotor=None),  # csv writes None as an empty cell
             row(11, 1.0, rotor=True),  # bool is not int here: "True"
             row(12, np.float64(0.123456789)),  # a numpy scalar: csv's path with its .6g
             row(13, 1.0, rotor=np.int64(2)),
             row(14, 3.0, severity="line\nbreak")]
    path = tmp_path / "trace.csv"
    w = TraceWriter(path, CHANNELS, N_ROTORS)
    for r in rows:
        w.write(r)
    w.close()
    assert path.read_bytes() == csv_text(rows).encode()
    assert w.rows == len(rows)


def test_the_file_holds_every_row_written_before_each_flush(tmp_path: Path) -> None:
    """Rows are kept and formatted at a flush (or a full batch): at every flush the file holds
    exactly the rows written so far, in order, csv's fallback rows among the fast ones."""
    path = tmp_path / "trace.csv"
    w = TraceWriter(path, CHANNELS, N_ROTORS)
    written: list[list[Any]] = []
    flush_after = {0, 1, 7, TRACE_BATCH_ROWS + 3, 2 * TRACE_BATCH_ROWS + 40}
    for k in range(3 * TRACE_BATCH_ROWS):
        r = row(10 * k, k / 7.0, severity="A,B" if k % 97 == 5 else "NA",
                rotor=None if k % 89 == 3 else k % 5)
        w.write(tuple(r))
        written.append(r)
        if k in flush_after:
            w.flush()
            assert path.read_bytes() == csv_text(written).encode()
    w.close()
    assert path.read_bytes() == csv_text(written).encode()
    assert w.rows == len(written)


def test_a_datagrams_packets_are_the_records_of_each_written_in_turn(tmp_path: Path) -> None:
    """TlogWriter.write_packets (one write per datagram) writes the bytes write() of each would."""
    packets = [bytes([0xFD, k]) + bytes(range(k, k + 10 + k)) for k in range(1, 6)]
    one, many = TlogWriter(tmp_path / "one.tlog"), TlogWriter(tmp_path / "many.tlog")
    for wall_s in (1_700_000_000.123457, 1_700_000_000.5):
        for p in packets:
            one.write(p, wall_s)
        many.write_packets(packets, wall_s)
    one.close()
    many.close()
    assert (tmp_path / "many.tlog").read_bytes() == (tmp_path / "one.tlog").read_bytes()
    assert many.count == one.count == 2 * len(packets)
