"""tools.fuzz's liveness figures from crafted datagrams on an injected clock: heartbeat gaps,
the pace from time_boot_ms (whole phase and slowest window), command ACKs, RSS and pid checks."""

from __future__ import annotations

import os

import pytest
from link_fakes import FakeAutopilot

from companion.mavlink.dialect import mavftc
from tools.fuzz import Phase, Watcher, _min_window_pace, pid_alive, rss_kb


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_gaps_pace_and_acks() -> None:
    clock = Clock()
    w = Watcher(None, clock)
    ap = FakeAutopilot()
    sim_ms = 0
    for step in range(450):  # 4.5 s wall at 10 ms, x5
        if step == 150:
            w.enter(Phase.DURING)
        if step == 300:
            w.enter(Phase.AFTER)
        stalled = 170 <= step < 230  # sim time stands still for 0.6 s of wall during the storm
        if not stalled:
            sim_ms += 50
        if step % 20 == 0 and not stalled:
            w.feed(ap.heartbeat())
        w.feed(ap.attitude(sim_ms))
        clock.t += 0.01
    w.feed(ap.ack(mavftc.MAV_CMD_REQUEST_MESSAGE))
    w.finish()
    before, during, after = (w.phases[p] for p in Phase)
    assert before.pace == pytest.approx(5.0, rel=0.02) and after.pace == pytest.approx(5.0, rel=0.02)
    assert during.pace == pytest.approx(3.0, rel=0.05)  # 0.6 s of 1.5 s stalled
    assert during.min_window_pace == pytest.approx(2.0, rel=0.05)  # the window with the stall
    assert before.min_window_pace == pytest.approx(5.0, rel=0.02)
    assert during.max_heartbeat_gap_s == pytest.approx(0.8, abs=0.011)  # step 160 → 240
    assert before.max_heartbeat_gap_s == pytest.approx(0.2, abs=0.011)
    assert w.acks[-1][1:] == (mavftc.MAV_CMD_REQUEST_MESSAGE, mavftc.MAV_RESULT_ACCEPTED)


def test_watch_ids_filter_and_bad_crc_is_counted() -> None:
    w = Watcher((1, 1), Clock())
    other = FakeAutopilot(system_id=7)
    w.feed(other.heartbeat())
    assert w.phases[Phase.BEFORE].heartbeats == 0
    bad = bytearray(FakeAutopilot().heartbeat())
    bad[-1] ^= 0xFF
    w.feed(bytes(bad))
    assert w.bad_frames == 1 and w.phases[Phase.BEFORE].heartbeats == 0


def test_min_window_pace() -> None:
    steady = [(k * 0.01, k * 50) for k in range(300)]
    assert _min_window_pace(steady, 1.0) == pytest.approx(5.0, rel=0.02)
    frozen = [(t, s if t < 1.0 else min(s, 5000)) for t, s in steady]
    assert _min_window_pace(frozen, 1.0) == pytest.approx(0.0, abs=0.06)
    assert _min_window_pace(steady[:50], 1.0) is None


def test_rss_and_pid() -> None:
    assert pid_alive(os.getpid())
    rss = rss_kb(os.getpid())
    assert rss is not None and rss > 1000
    assert rss_kb(2**22 + 7) is None
