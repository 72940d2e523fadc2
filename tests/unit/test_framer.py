"""companion.mavlink.framer against packets pymavlink packs (the reference for the wire layout)."""

from __future__ import annotations

import struct

from hypothesis import given
from hypothesis import strategies as st

from companion.mavlink import framer
from companion.mavlink.dialect import mavftc


def _mav(sysid: int = 1, compid: int = 1, signing_key: bytes | None = None) -> mavftc.MAVLink:
    m = mavftc.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    m.robust_parsing = True
    if signing_key is not None:
        m.signing.secret_key = signing_key
        m.signing.link_id = 3
        m.signing.timestamp = 1234
        m.signing.sign_outgoing = True
    return m


def _attitude(mav: mavftc.MAVLink, t_ms: int = 10) -> bytes:
    return bytes(mav.attitude_encode(t_ms, 0.1, -0.2, 0.3, 0.0, 0.0, 0.0).pack(mav))


def test_a_packet_is_framed_as_pymavlink_packs_it() -> None:
    mav = _mav(sysid=7, compid=42)
    buf = _attitude(mav)
    p = framer.packet_at(buf, 0)
    assert p == framer.Packet(mavftc.MAVLINK_MSG_ID_ATTITUDE, 7, 42, 0, len(buf), False)
    assert framer.packet_length(buf) == len(buf)


def test_message_ids_above_255_use_all_three_bytes() -> None:
    mav = _mav()
    buf = bytes(mav.actuator_output_status_encode(1, 4, [1500.0] * 32).pack(mav))
    p = framer.packet_at(buf, 0)
    assert p is not None and p.msg_id == mavftc.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS == 375


def test_a_signed_packet_includes_its_signature() -> None:
    mav = _mav(signing_key=bytes(range(32)))
    buf = _attitude(mav)
    p = framer.packet_at(buf, 0)
    assert p is not None and p.signed and p.end == len(buf)
    assert len(buf) == framer.MIN_V2_PACKET_LEN + buf[1] + framer.SIGNATURE_LEN


def test_a_datagram_of_several_packets_and_a_cut_tail() -> None:
    mav = _mav()
    packets = [_attitude(mav, t) for t in range(5)]
    whole = b"".join(packets)
    assert [p.end - p.start for p in framer.iter_packets(whole)] == [len(x) for x in packets]
    cut = whole[:-3]
    assert len(list(framer.iter_packets(cut))) == 4
    assert framer.unframed_tail(cut) == sum(len(x) for x in packets[:4])
    garbage = whole[:len(packets[0])] + b"\x00\x01\x02" + whole[len(packets[0]):]
    assert len(list(framer.iter_packets(garbage))) == 1
    assert framer.unframed_tail(garbage) == len(packets[0])


def test_mavlink1_packets_are_framed() -> None:
    mav = _mav(sysid=3, compid=4)
    mav.WIRE_PROTOCOL_VERSION = "1.0"
    msg = mavftc.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3)
    buf = bytes(msg.pack(mav, force_mavlink1=True))
    assert buf[0] == framer.STX_V1
    assert framer.packet_at(buf, 0) == framer.Packet(0, 3, 4, 0, len(buf), False)


def test_tlog_records_and_a_file_cut_mid_packet() -> None:
    mav = _mav()
    records = [struct.pack(">Q", 1_000_000 + i) + _attitude(mav, i) for i in range(3)]
    buf = b"".join(records)
    got = list(framer.iter_tlog(buf))
    assert [r.t_usec for r in got] == [1_000_000, 1_000_001, 1_000_002]
    assert got[-1].packet.end == len(buf)
    got_cut = list(framer.iter_tlog(buf[:-1]))
    assert len(got_cut) == 2 and got_cut[-1].packet.end == len(records[0]) + len(records[1])


def test_crc_check_accepts_a_good_packet_and_rejects_a_flipped_byte() -> None:
    crc = mavftc.mcrf4xx
    mav = _mav()
    buf = bytearray(_attitude(mav))
    p = framer.packet_at(buf, 0)
    assert p is not None
    extra = mavftc.MAVLink_attitude_message.crc_extra
    assert framer.v2_crc_ok(buf, p, extra, crc)
    assert not framer.v2_crc_ok(buf, p, extra ^ 1, crc)
    buf[12] ^= 0x40
    assert not framer.v2_crc_ok(buf, p, extra, crc)


@given(st.binary(max_size=300))
def test_random_bytes_never_raise_and_packets_stay_inside_the_buffer(data: bytes) -> None:
    for p in framer.iter_packets(data):
        assert 0 <= p.start < p.end <= len(data)
    for r in framer.iter_tlog(data):
        assert r.packet.end <= len(data)
    assert 0 <= framer.unframed_tail(data) <= len(data)
