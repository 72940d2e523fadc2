"""The link's inline framing (the datagram splitter's ``packets`` and the tlog reader) frames
exactly what the project's framer frames, on the real recordings in tests/data: the length rule is
written out there for speed, and this pins it to :mod:`companion.mavlink.framer`."""

from __future__ import annotations

from pathlib import Path

import pytest

from companion.link.transport import TLOG_S_PER_US, DatagramSplitter, TlogReader
from companion.mavlink.framer import STX_V2, iter_packets, iter_tlog

DATA = Path(__file__).resolve().parents[1] / "data"
LOGS = sorted(DATA.glob("*/*.tlog"))
#: a MAVLink 1 packet of HEARTBEAT's size from system 7 (its CRC not right: framing only)
V1_PACKET = bytes((0xFE, 9, 0, 7, 1, 0)) + bytes(9) + b"\x12\x34"


def test_there_are_logs() -> None:
    assert len(LOGS) >= 5


@pytest.mark.parametrize("log", LOGS, ids=lambda p: f"{p.parent.name}/{p.stem}")
def test_tlog_reader_frames_each_record_as_the_framer(log: Path) -> None:
    data = log.read_bytes()
    want = [(r.t_usec * TLOG_S_PER_US, r.packet.msg_id, r.packet.sysid, r.packet.compid)
            for r in iter_tlog(data)]
    reader = TlogReader(log, n_rotors=4)
    got = []
    while recs := reader.read():
        got += [(t, mid, sysid, compid) for t, _kind, mid, sysid, compid, _ in recs]
    assert got == want and len(want) > 1000


@pytest.mark.parametrize("log", LOGS[:2], ids=lambda p: f"{p.parent.name}/{p.stem}")
def test_datagram_packets_are_the_framers_v2_packets(log: Path) -> None:
    """Datagrams made of a recording's packets, 1..9 per datagram, some cut short, some with a
    MAVLink 1 packet or garbage inside: the splitter returns the framer's whole MAVLink 2 packets
    up to the first byte it leaves to pymavlink, and that byte on as its tail."""
    data = log.read_bytes()
    packets = [data[r.packet.start:r.packet.end] for r in iter_tlog(data)][:3000]
    assert all(p[0] == STX_V2 for p in packets)  # the recordings are MAVLink 2 only
    k = checked = 0
    while k < len(packets):
        n = 1 + k % 9
        dgram = b"".join(packets[k:k + n])
        if k % 5 == 1:
            dgram = dgram[:-3]  # cut short
        elif k % 5 == 2:
            dgram += V1_PACKET + packets[k]
        elif k % 5 == 3:
            dgram = dgram[:7] + b"\x00garbage" + dgram[7:]
        k += n
        got, tail = DatagramSplitter.packets(dgram)
        want, i = [], 0
        for p in iter_packets(dgram):
            if dgram[p.start] != STX_V2:
                break
            want.append(dgram[p.start:p.end])
            i = p.end
        assert got == want
        assert tail == dgram[i:]
        checked += 1
    assert checked > 300


def test_tlog_reader_frames_mavlink1_records_as_the_framer(tmp_path: Path) -> None:
    """The recordings hold MAVLink 2 only: MAVLink 1 records put between a recording's records
    frame alike."""
    data = LOGS[0].read_bytes()
    records = [data[r.packet.start - 8:r.packet.end] for r in iter_tlog(data)][:400]
    stamp = (1_700_000_000_000_000).to_bytes(8, "big")
    mixed = b"".join(r + (stamp + V1_PACKET if i % 3 == 0 else b"") for i, r in enumerate(records))
    log = tmp_path / "mixed.tlog"
    log.write_bytes(mixed)
    want = [(r.packet.msg_id, r.packet.sysid, r.packet.compid, r.packet.end - r.packet.start)
            for r in iter_tlog(mixed)]
    assert sum(1 for w in want if w[1] == 7) == len(records) // 3 + 1
    reader = TlogReader(log, n_rotors=4)
    got = []
    while recs := reader.read():
        got += [(mid, sysid, compid) for _t, _kind, mid, sysid, compid, _ in recs]
    assert got == [w[:3] for w in want]
