"""tools.fuzz frames: valid ones decode with pymavlink to the message they claim, mutated ones are
what their kind says, and the project's framer and the companion's datagram path never raise on any."""

from __future__ import annotations

import math
import struct
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from link_fakes import DatagramConnection, FakeAutopilot

from companion.link import Link, LinkConfig
from companion.mavlink import framer
from companion.mavlink.dialect import mavftc
from companion.model.vehicle import load_profile
from tools.fuzz import (
    BATCH_MAX_FRAMES,
    EXTEND_MAX_BYTES,
    FLIP_MAX_BYTES,
    FOCUS_MESSAGES,
    GARBAGE_MAX_BYTES,
    FrameGenerator,
    FuzzFrame,
    Kind,
    message_plan,
)

GEN = FrameGenerator(seed=0)
SEEDS = st.integers(0, 2**31)
INDICES = st.integers(0, 2**40)
FAST = settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
PELICAN = load_profile("pelican")


def _gen(seed: int) -> FrameGenerator:
    return GEN if seed == GEN.seed else FrameGenerator(seed)


def _parser() -> Any:
    p = mavftc.MAVLink(None)
    p.robust_parsing = True
    return p


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return (math.isnan(a) and math.isnan(b)) or a == b
    return bool(a == b)


def _check_decoded(m: Any, f: FuzzFrame) -> None:
    assert m.get_msgId() == f.msg_id
    assert (m.get_srcSystem(), m.get_srcComponent()) == (f.sysid, f.compid)
    assert f.values is not None
    for name, want in f.values.items():
        got = getattr(m, name)
        if isinstance(want, bytes):
            text = want.split(b"\x00", 1)[0]
            # pymavlink hands strings back as str (decoded, lossy for non-ASCII) or bytes
            if isinstance(got, bytes):
                assert got.rstrip(b"\x00") == want.rstrip(b"\x00"), name
            elif text.isascii():
                assert got.rstrip("\x00") == text.decode("ascii"), name
        elif isinstance(want, list):
            assert len(got) == len(want) and all(_same(x, y) for x, y in zip(got, want, strict=True)), name
        else:
            assert _same(got, want), (name, got, want)


def test_every_message_of_the_dialect_has_a_plan_matching_its_struct() -> None:
    for cls in mavftc.mavlink_map.values():
        plan = message_plan(cls)
        assert plan.unpacker.format == cls.unpacker.format
    assert len(GEN.plans) == len(mavftc.mavlink_map)
    assert all(hasattr(mavftc, f"MAVLINK_MSG_ID_{n}") for n in FOCUS_MESSAGES)


def test_frame_i_is_a_pure_function_of_seed_and_index() -> None:
    a = [GEN.frame(i) for i in range(200)]
    fresh = FrameGenerator(seed=0)
    again = [fresh.frame(i) for i in range(200)]
    assert [(f.kind, f.data, f.sources) for f in a] == [(f.kind, f.data, f.sources) for f in again]
    other = FrameGenerator(seed=1)
    assert [f.data for f in a] != [other.frame(i).data for i in range(200)]
    assert {f.kind for f in a} == set(Kind)


@FAST
@given(SEEDS, INDICES)
def test_valid_frames_decode_to_the_message_they_claim(seed: int, index: int) -> None:
    f = _gen(seed).frame(index, Kind.VALID)
    msgs = _parser().parse_buffer(f.data)
    assert msgs is not None and len(msgs) == 1, msgs
    assert msgs[0].get_type() != "BAD_DATA"
    _check_decoded(msgs[0], f)
    # trailing zeros truncated as a MAVLink 2 sender must (at least one payload byte stays)
    assert f.data[1] == 1 or f.data[framer.V2_HEADER_LEN + f.data[1] - 1] != 0


@FAST
@given(SEEDS, INDICES)
def test_valid_v1_frames_decode_too(seed: int, index: int) -> None:
    f = _gen(seed).frame(index, Kind.VALID_V1)
    assert f.data[0] == framer.STX_V1
    msgs = _parser().parse_buffer(f.data)
    assert msgs is not None and len(msgs) == 1 and msgs[0].get_type() != "BAD_DATA"
    _check_decoded(msgs[0], f)


@FAST
@given(SEEDS, INDICES)
def test_a_batch_is_whole_valid_frames_back_to_back(seed: int, index: int) -> None:
    f = _gen(seed).frame(index, Kind.BATCH)
    assert 2 <= len(f.sources) <= BATCH_MAX_FRAMES and f.data == b"".join(f.sources)
    packets = list(framer.iter_packets(f.data))
    assert [f.data[p.start:p.end] for p in packets] == list(f.sources)
    msgs = _parser().parse_buffer(f.data) or []
    assert len(msgs) == len(f.sources) and all(m.get_type() != "BAD_DATA" for m in msgs)
    _check_decoded(msgs[0], f)


@FAST
@given(SEEDS, INDICES)
def test_mutated_frames_are_what_their_kind_says(seed: int, index: int) -> None:
    g = _gen(seed)
    flipped = g.frame(index, Kind.FLIPPED)
    (src,) = flipped.sources
    assert len(flipped.data) == len(src)
    assert 1 <= sum(a != b for a, b in zip(flipped.data, src, strict=True)) <= FLIP_MAX_BYTES

    truncated = g.frame(index, Kind.TRUNCATED)
    (src,) = truncated.sources
    assert len(truncated.data) < len(src) and src.startswith(truncated.data)

    extended = g.frame(index, Kind.EXTENDED)
    (src,) = extended.sources
    assert extended.data.startswith(src) and 1 <= len(extended.data) - len(src) <= EXTEND_MAX_BYTES

    wrong = g.frame(index, Kind.WRONG_LENGTH)
    (src,) = wrong.sources
    assert wrong.data[1] != src[1] and wrong.data[:1] + wrong.data[2:] == src[:1] + src[2:]

    spliced = g.frame(index, Kind.SPLICED)
    a, b = spliced.sources
    assert any(spliced.data == a[:k] + b[len(b) - (len(spliced.data) - k):] for k in range(1, len(a)))

    garbage = g.frame(index, Kind.GARBAGE)
    assert 1 <= len(garbage.data) <= GARBAGE_MAX_BYTES and garbage.msg_id is None


@FAST
@given(SEEDS, INDICES)
def test_overlong_frames_carry_a_right_crc_and_more_payload_than_their_message(seed: int, index: int) -> None:
    f = _gen(seed).frame(index, Kind.OVERLONG)
    cls = mavftc.mavlink_map[f.msg_id]
    p = framer.packet_at(f.data, 0)
    assert p is not None and p.end == len(f.data) and p.msg_id == f.msg_id
    assert framer.v2_crc_ok(f.data, p, cls.crc_extra, mavftc.mcrf4xx)
    assert f.data[1] > cls.unpacker.size or cls.unpacker.size >= 255
    # pymavlink takes it (the surplus is ignored) as the message it was made from
    m = _parser().decode(bytearray(f.data))
    _check_decoded(m, f)


def _frame_soup(seed: int, index: int, n: int) -> list[bytes]:
    g = _gen(seed)
    return [g.frame(index + k).data for k in range(n)]


@FAST
@given(SEEDS, INDICES)
def test_the_framer_never_raises(seed: int, index: int) -> None:
    for data in _frame_soup(seed, index, 20):
        end = framer.unframed_tail(data)
        assert 0 <= end <= len(data)
        for p in framer.iter_packets(data):
            assert p.start < p.end <= len(data)
            cls = mavftc.mavlink_map.get(p.msg_id)
            if cls is not None and data[p.start] == framer.STX_V2:
                framer.v2_crc_ok(data, p, cls.crc_extra, mavftc.mcrf4xx)
        for i in range(0, len(data), 7):
            framer.packet_length(data, i)
            framer.packet_at(data, i)
        list(framer.iter_tlog(struct.pack(">Q", 1) + data))


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(SEEDS, INDICES)
def test_the_companion_link_never_raises_on_fuzz_datagrams(seed: int, index: int) -> None:
    """Through companion.link.Link's UDP path (the datagram split and the fast decoders), with a
    real autopilot heartbeat first so the telemetry handlers run too."""
    conn = DatagramConnection()
    ap = FakeAutopilot()
    conn.chunks = [ap.heartbeat(), *ap.frame(1000)] + _frame_soup(seed, index, 200)
    link = Link("fuzz", PELICAN, LinkConfig(dry_run=True), connection=conn)
    while conn.chunks:
        link.poll(max_messages=50, timeout_s=0.0)
    assert link.stats.messages_in > 0
    link.close()


@pytest.mark.parametrize("kind", list(Kind))
def test_every_kind_can_be_drawn_alone(kind: Kind) -> None:
    g = FrameGenerator(seed=3, mix={kind: 1.0})
    assert {g.frame(i).kind for i in range(20)} == {kind}
