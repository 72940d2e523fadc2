"""The SITL endpoint's parts on their own: routing, the parameter protocol's integer encoding, pacing."""

from __future__ import annotations

import struct
from typing import Any

import pytest

from companion.mavlink.dialect import mavftc
from sitl.pacing import DEADLINE_SLACK_S, LOCKSTEP_STALL_S, RESYNC_LAG_S, Lockstep, LoopStats, Pacer
from sitl.param_protocol import PARAM_BURST, ParamProtocol, bytewise_int
from sitl.params import REAL32, autopilot_params
from sitl.routing import Router


class FakeLink:
    """What routing and the parameter protocol use of a link: ``seen``, ``send``, ``write_raw``."""

    def __init__(self, seen: set[tuple[int, int]] | None = None) -> None:
        self.seen = set(seen or ())
        self.raw: list[bytes] = []
        self.sent: list[Any] = []
        self.param_queue: list[str] = []
        self.param_bytewise = False

    def write_raw(self, buf: bytes) -> None:
        self.raw.append(buf)

    def send(self, msg: Any) -> None:
        self.sent.append(msg)


class FakeMsg:
    def get_msgbuf(self) -> bytes:
        return b"packet"


def router() -> tuple[Router, FakeLink, FakeLink, FakeLink]:
    origin, gcs, other = FakeLink(), FakeLink({(255, 190)}), FakeLink({(2, 1)})
    return Router([origin, gcs, other], 1, 1), origin, gcs, other  # type: ignore[list-item]


def test_only_broadcasts_and_our_own_address_are_ours() -> None:
    r = router()[0]
    assert r.for_us(0, 0) and r.for_us(0, 7) and r.for_us(1, 0) and r.for_us(1, 1)
    assert not r.for_us(1, 2) and not r.for_us(2, 0) and not r.for_us(2, 1)


def test_a_message_goes_where_its_target_was_seen_and_never_back() -> None:
    r, origin, gcs, other = router()
    r.route(origin, FakeMsg(), 2, 1)  # type: ignore[arg-type]
    assert other.raw == [b"packet"] and gcs.raw == [] and origin.raw == []
    r.route(origin, FakeMsg(), 2, 0)  # any component of system 2
    assert len(other.raw) == 2
    r.route(origin, FakeMsg(), 0, 0)  # broadcast: every other link
    assert len(gcs.raw) == 1 and len(other.raw) == 3 and origin.raw == []
    r.route(origin, FakeMsg(), 1, 1)  # ours alone
    assert len(gcs.raw) == 1 and len(other.raw) == 3
    assert r.routable(origin, 255, 190) and not r.routable(origin, 9, 1)
    assert not r.routable(gcs, 255, 190)  # seen only on the link it came from


def test_bytewise_int_reads_only_denormals() -> None:
    for i in (1, 2, 15, 255, 2**22):
        as_float = struct.unpack("<f", struct.pack("<i", i))[0]
        assert bytewise_int(as_float) == i
    for v in (0.0, 1.0, 3.0, 0.5, float("nan"), float("inf")):
        assert bytewise_int(v) is None


def protocol() -> tuple[ParamProtocol, list[FakeLink], list[str]]:
    params = autopilot_params(4, 500.0, {mavftc.MAVLINK_MSG_ID_ATTITUDE: 100.0})
    links = [FakeLink(), FakeLink()]
    texts: list[str] = []
    errors: list[int] = []
    proto = ParamProtocol(params, links, lambda: errors.append(1), lambda sev, t: texts.append(t))  # type: ignore[arg-type]
    return proto, links, texts


def test_a_list_goes_out_in_bursts_and_a_repeat_does_not_restart_it() -> None:
    proto, links, _ = protocol()
    link = links[0]
    proto.on_request_list(link, None)  # type: ignore[arg-type]
    n = len(link.param_queue)
    assert n == len(proto.params) > PARAM_BURST
    proto.send_burst(link)  # type: ignore[arg-type]
    assert len(link.sent) == PARAM_BURST and len(link.param_queue) == n - PARAM_BURST
    proto.on_request_list(link, None)  # type: ignore[arg-type]
    assert len(link.param_queue) == n - PARAM_BURST
    assert [m.param_index for m in link.sent] == list(range(PARAM_BURST))


class SetMsg:
    def __init__(self, name: str, value: float, param_type: int) -> None:
        self.param_id = name
        self.param_value = value
        self.param_type = param_type


def test_a_bytewise_set_switches_that_link_to_bytewise_answers() -> None:
    proto, links, texts = protocol()
    bits = struct.unpack("<f", struct.pack("<i", 1))[0]
    assert proto.on_set(links[0], SetMsg("SYS_FAILURE_EN", bits, mavftc.MAV_PARAM_TYPE_INT32)) == 2  # type: ignore[arg-type]
    assert proto.params.get_int("SYS_FAILURE_EN") == 1 and not texts
    assert links[0].param_bytewise and not links[1].param_bytewise
    assert links[0].sent[-1].param_value == pytest.approx(bits, abs=0.0)  # bytewise on this link
    assert links[1].sent[-1].param_value == 1.0  # C cast on the other
    assert links[1].sent[-1].param_type != REAL32


def test_a_refused_set_sends_nothing_and_says_why() -> None:
    proto, links, texts = protocol()
    assert proto.on_set(links[0], SetMsg("NO_SUCH_PARAM", 1.0, REAL32)) == 0  # type: ignore[arg-type]
    assert texts and links[0].sent == [] and links[1].sent == []


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_pacer_counts_a_miss_and_resyncs_when_far_behind() -> None:
    clock, st = Clock(), LoopStats()
    pacer = Pacer(clock, 2.0)
    pacer.anchor(clock.t, 0.0)
    pacer.account(clock.t + DEADLINE_SLACK_S / 2, 0.0, st)  # late, but within the slack
    assert st.deadline_misses == 0 and st.resyncs == 0
    pacer.account(clock.t + 2 * DEADLINE_SLACK_S, 0.0, st)
    assert st.deadline_misses == 1 and st.resyncs == 0
    clock.t += 2 * RESYNC_LAG_S
    pacer.account(clock.t, 0.0, st)  # far behind: re-anchored at now
    assert st.deadline_misses == 2 and st.resyncs == 1
    assert st.max_lag_s == pytest.approx(2 * RESYNC_LAG_S)
    assert pacer.target(0.0) == clock.t
    pacer.resync_if_far_behind(clock.t + RESYNC_LAG_S / 2, 0.0, st)  # behind, not far: kept
    assert st.resyncs == 1 and pacer.target(0.0) == clock.t
    # sim 0.02 s at 2x is due 0.01 s of wall time after the anchor
    assert pacer.target(0.02) == pytest.approx(clock.t + 0.01)


def test_pacer_sleep_ends_at_input_not_at_the_timer() -> None:
    import socket
    import time

    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        rx.bind(("127.0.0.1", 0))
        pacer = Pacer(time.monotonic, 1.0)
        t0 = time.monotonic()
        pacer.anchor(t0, 0.0)
        assert pacer.sleep(t0 + 0.05, [rx.fileno()]) is False  # the timer, no input
        assert time.monotonic() - t0 >= 0.05
        assert pacer.slept_s >= 0.05
        tx.sendto(b"x", rx.getsockname())
        t1 = time.monotonic()
        assert pacer.sleep(t1 + 10.0, [rx.fileno()]) is True  # input ends the sleep at once
        assert time.monotonic() - t1 < 5.0
        # a wake-up time already passed (a loop that is always due) still sees the input
        assert pacer.sleep(t1 - 1.0, [rx.fileno()]) is True
        rx.recv(16)
        assert pacer.sleep(t1 - 1.0, [rx.fileno()]) is False
    finally:
        rx.close()
        tx.close()


def test_lockstep_holds_at_the_companions_stamp_plus_its_allowance() -> None:
    ls = Lockstep(200)
    assert not ls.hold(10_000, 0.0)  # nothing from the companion yet: never held
    assert ls.seen(1_000, 1_050, 0.0) and ls.companion_ms == 1_000 and ls.max_lag_ms == 50
    assert not ls.hold(1_199, 0.1)
    assert ls.hold(1_200, 0.1) and ls.holds == 1
    assert ls.hold(1_200, 0.3) and ls.holds == 1  # one hold, however often asked
    assert not ls.seen(5_000, 1_200, 0.4)  # a stamp ahead of our clock is no progress
    assert ls.hold(1_200, 0.4)
    assert ls.seen(1_100, 1_200, 0.5) and not ls.hold(1_200, 0.5)
    assert ls.held_s == pytest.approx(0.4)
    assert ls.seen(900, 1_200, 0.6) and ls.companion_ms == 1_100  # older stamps do not move it back
    assert ls.max_lag_ms == 300


def test_lockstep_lets_go_of_a_silent_companion_until_it_shows_progress() -> None:
    ls = Lockstep(200)
    ls.seen(1_000, 1_000, 0.0)
    assert ls.hold(1_200, 0.5) and ls.release_at_s() == pytest.approx(LOCKSTEP_STALL_S)
    assert not ls.hold(1_200, LOCKSTEP_STALL_S + 0.1) and ls.released == 1
    assert not ls.hold(5_000, LOCKSTEP_STALL_S + 0.5) and ls.released == 1  # counted once per stall
    ls.seen(4_900, 5_000, LOCKSTEP_STALL_S + 0.6)
    assert ls.hold(5_100, LOCKSTEP_STALL_S + 0.7)  # progress again: held again


def test_lockstep_off_never_holds() -> None:
    ls = Lockstep(None)
    ls.seen(0, 0, 0.0)
    assert not ls.hold(10**9, 0.0) and ls.holds == 0
