"""The companion's loop: it waits on its link socket until input or the next thing it must do,
input has a time budget per poll (the HEARTBEAT cannot be starved), and zenoh is published on a
thread of its own through a bounded queue."""

from __future__ import annotations

import math
import socket
import threading
import time
from collections.abc import Callable
from typing import Any

from link_fakes import DatagramConnection, FakeAutopilot, FakeClock, free_udp_socket, parse_all

from companion.app import MAX_WAIT_S, AppConfig, Companion
from companion.link import HEARTBEAT_PERIOD_S, Link, LinkConfig, LinkState
from companion.link.link import INPUT_BUDGET_S
from companion.mavlink.dialect import mavftc
from companion.model.vehicle import load_profile
from companion.telemetry.publish import NullTelemetry
from companion.telemetry_queue import QueuedTelemetry

PELICAN = load_profile("pelican")


def test_poll_sleeps_on_the_socket_until_its_timeout() -> None:
    """No input: one poll blocks for its timeout (it does not spin) and sends what is due."""
    sock = free_udp_socket()
    link = Link(f"udpout:127.0.0.1:{sock.getsockname()[1]}", PELICAN, LinkConfig())
    try:
        link.poll(timeout_s=0.0)  # the first HEARTBEAT
        cpu0, t0 = time.process_time(), time.monotonic()
        link.poll(timeout_s=0.2)
        waited, cpu = time.monotonic() - t0, time.process_time() - cpu0
        assert waited >= 0.19
        assert cpu < 0.05  # asleep, not polling
    finally:
        link.close()
        sock.close()


def test_poll_wakes_for_input_at_once() -> None:
    sock = free_udp_socket()
    ap = FakeAutopilot()
    link = Link(f"udpout:127.0.0.1:{sock.getsockname()[1]}", PELICAN, LinkConfig())
    try:
        link.poll(timeout_s=0.0)
        _, addr = sock.recvfrom(65536)
        timer = threading.Timer(0.05, lambda: sock.sendto(ap.heartbeat(), addr))
        timer.start()
        t0 = time.monotonic()
        link.poll(timeout_s=2.0)
        assert time.monotonic() - t0 < 1.0
        assert link.state is LinkState.CONNECTED
        timer.join()
    finally:
        link.close()
        sock.close()


def test_next_due_is_the_heartbeat_then_the_loss_deadline() -> None:
    clock = FakeClock(100.0)
    conn = DatagramConnection()
    ap = FakeAutopilot()
    link = Link("fake", PELICAN, LinkConfig(stream_check_window_s=10.0), clock=clock, connection=conn)
    link.poll(timeout_s=0.0)  # sends the first HEARTBEAT at 100.0
    assert link.next_due_s() == 100.0 + HEARTBEAT_PERIOD_S  # nothing else is scheduled
    conn.chunks.append(ap.heartbeat())
    clock.t = 100.5
    link.poll(timeout_s=0.0)
    # connected: the loss rules' deadline is later than the next HEARTBEAT
    assert link.next_due_s() == 101.0
    clock.t = 101.0
    link.poll(timeout_s=0.0)
    heartbeats = [m for b in conn.written for m in parse_all(b) if m.get_type() == "HEARTBEAT"]
    assert len(heartbeats) == 2
    assert link.next_due_s() == min(102.0, 100.5 + link.config.silence_timeout_s)


def test_command_retry_is_a_deadline() -> None:
    clock = FakeClock(10.0)
    link = Link("fake", PELICAN, LinkConfig(), clock=clock, connection=DatagramConnection())
    link.poll(timeout_s=0.0)
    link.commands.submit(mavftc.MAV_CMD_NAV_LAND, (), 1, 1, clock.t)
    assert link.next_due_s() == 10.0 + link.commands.config.retry_interval_s


class _Flood(DatagramConnection):
    """Endless input whose every datagram costs a given time to read (a storm)."""

    def __init__(self, datagram: bytes, cost_s: float) -> None:
        super().__init__()
        self.datagram = datagram
        self.cost_s = cost_s
        self.reads = 0

    def recv_from(self, n: int = 0) -> tuple[bytes, Any]:
        self.reads += 1
        end = time.perf_counter() + self.cost_s
        while time.perf_counter() < end:
            pass
        return self.datagram, ("127.0.0.1", 1)


def test_a_flood_cannot_starve_the_heartbeat() -> None:
    """Input that never ends: each poll stops at its time budget and the HEARTBEAT goes out."""
    clock = FakeClock(0.0)
    ap = FakeAutopilot(system_id=7)  # not ours to find: read and dropped
    conn = _Flood(ap.attitude(1), 0.001)
    link = Link("fake", PELICAN, LinkConfig(), clock=clock, connection=conn)
    t0 = time.monotonic()
    link.poll(max_messages=10**6, timeout_s=0.0)
    assert time.monotonic() - t0 >= INPUT_BUDGET_S  # (no upper bound: a loaded host may preempt us)
    assert link.stats.input_budget_hits == 1
    assert conn.reads <= INPUT_BUDGET_S / conn.cost_s + 1  # stopped at the budget, not the count
    assert [m.get_type() for b in conn.written for m in parse_all(b)] == ["HEARTBEAT"]


def test_the_app_waits_until_its_next_due() -> None:
    clock = FakeClock(50.0)
    link = Link("fake", PELICAN, LinkConfig(), clock=clock, connection=DatagramConnection())
    app = Companion(AppConfig(master="fake", vehicle="pelican"), PELICAN, link=link)
    try:
        app.step(timeout_s=0.0)
        assert 0.0 < app.wait_s() <= MAX_WAIT_S
        clock.t += HEARTBEAT_PERIOD_S  # the HEARTBEAT is due: no wait
        assert app.wait_s() == 0.0
    finally:
        app.close()


class _Recorder(NullTelemetry):
    """A publisher that records what reached it and on which thread; can be made to stall."""

    def __init__(self) -> None:
        super().__init__("v1")
        self.calls: list[tuple[str, Any]] = []
        self.threads: set[str] = set()
        self.stall = threading.Event()
        self.stall.set()
        self.closed = False

    @property
    def enabled(self) -> bool:
        return True

    def publish_estimate(self, t_boot_ms: int, f_hat: Any, rotor_f_hat: Any, residual_norm: float) -> bool:
        self.stall.wait()
        self.threads.add(threading.current_thread().name)
        self.calls.append(("estimate", t_boot_ms))
        return True

    def publish_event(self, event: Any) -> bool:
        self.threads.add(threading.current_thread().name)
        self.calls.append(("event", event["type"]))
        return True

    def close(self) -> None:
        self.closed = True


def test_queued_telemetry_publishes_in_order_on_its_thread() -> None:
    rec = _Recorder()
    q = QueuedTelemetry(rec, period_s=0.01)
    for t in range(5):
        q.publish_estimate(t, (0.0,) * 4, (0.0,) * 4, 0.0)
    q.publish_event({"type": "severity"})
    q.close()
    assert rec.calls == [("estimate", t) for t in range(5)] + [("event", "severity")]
    assert rec.threads == {"zenoh-publish"}
    assert rec.closed


def test_a_stalled_zenoh_never_blocks_the_loop() -> None:
    rec = _Recorder()
    rec.stall.clear()  # the publisher hangs in its first put
    q = QueuedTelemetry(rec, period_s=0.001, capacity=8)
    t0 = time.monotonic()
    accepted = sum(q.publish_estimate(t, (0.0,) * 4, (0.0,) * 4, 0.0) for t in range(100))
    assert time.monotonic() - t0 < 0.5
    assert accepted <= 8 + 1  # the bound (one may be in the stalled put already)
    assert q.dropped == 100 - accepted
    rec.stall.set()
    q.close()
    assert len(rec.calls) == accepted


def test_loss_of_the_socket_peer_is_not_a_busy_loop() -> None:
    """udpout to a port nobody listens on: reads fail (ECONNREFUSED) and the poll still sleeps."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    link = Link(f"udpout:127.0.0.1:{port}", PELICAN, LinkConfig())
    try:
        cpu0 = time.process_time()
        for _ in range(5):
            link.poll(timeout_s=0.04)
        assert time.process_time() - cpu0 < 0.1
    finally:
        link.close()


def test_heartbeat_gaps_reads_the_senders_own_stamps(tmp_path: Any) -> None:
    from link_fakes import write_tlog

    from tools.heartbeat_gaps import heartbeat_gaps

    ours, theirs = FakeAutopilot(1, 191), FakeAutopilot(1, 1)
    records = [(100.0, ours.heartbeat()), (100.5, theirs.heartbeat()), (101.0, ours.heartbeat()),
               (102.4, ours.heartbeat()), (103.0, theirs.heartbeat())]
    g = heartbeat_gaps(write_tlog(tmp_path / "c.tlog", records).read_bytes())
    assert g is not None
    assert g.heartbeats == 3 and g.over == 1
    assert abs(g.longest_s - 1.4) < 1e-6 and abs(g.longest_at_s - 1.0) < 1e-6


def test_a_udp_poll_reads_what_waits_and_no_more() -> None:
    """The datagrams waiting are read and handled, each whole; the poller, not one more read that
    finds nothing, says when the socket is empty."""
    sock = free_udp_socket()
    ap = FakeAutopilot()
    link = Link(f"udpout:127.0.0.1:{sock.getsockname()[1]}", PELICAN, LinkConfig())
    reads: list[int] = []
    read = link._read_datagram

    def counted() -> tuple[bytes, Any]:
        data, addr = read()
        reads.append(len(data))
        return data, addr

    link._read_datagram = counted  # type: ignore[method-assign]
    try:
        link.poll(timeout_s=0.0)  # the first HEARTBEAT tells the socket our address
        _, addr = sock.recvfrom(65536)
        sock.sendto(ap.heartbeat(), addr)
        sock.sendto(b"".join(ap.frame(10)), addr)  # one datagram of the frame's messages
        deadline = time.monotonic() + 2.0
        while link.stats.samples == 0 and time.monotonic() < deadline:
            link.poll(max_messages=1, timeout_s=0.1)  # a datagram is handled whole
        assert link.stats.samples == 1
        assert reads and 0 not in reads  # never a read that found nothing
        assert link.stats.messages_in == 1 + len(ap.frame(10))
    finally:
        link.close()
        sock.close()


def test_a_burst_on_a_socket_is_drained_one_datagram_per_poll_in_order() -> None:
    """A socket with a poller: a poll reads one datagram and asks nothing more of the poller (the
    next poll's wait says whether more is waiting), so consecutive polls drain a burst, every
    frame a sample, in the order sent."""
    sock = free_udp_socket()
    ap = FakeAutopilot()
    link = Link(f"udpout:127.0.0.1:{sock.getsockname()[1]}", PELICAN, LinkConfig())
    asked: list[float] = []
    ready = link._wait.ready

    def counted() -> bool:
        asked.append(time.monotonic())
        return ready()

    link._wait.ready = counted  # type: ignore[method-assign]
    try:
        link.poll(timeout_s=0.0)  # the first HEARTBEAT tells the socket our address
        _, addr = sock.recvfrom(65536)
        sock.sendto(ap.heartbeat(), addr)
        stamps = [10 * k for k in range(1, 21)]
        for t in stamps:
            sock.sendto(b"".join(ap.frame(t)), addr)
        time.sleep(0.05)  # the whole burst waits in the socket
        got: list[int] = []
        polls = 0
        deadline = time.monotonic() + 5.0
        while len(got) < len(stamps) and time.monotonic() < deadline:
            got += [s.t_boot_ms for s in link.poll(timeout_s=0.1).samples]
            polls += 1
        assert got == stamps
        assert polls == 1 + len(stamps)  # the HEARTBEAT's datagram, then one per frame
        assert asked == []  # one wait per datagram: never "anything more?"
    finally:
        link.close()
        sock.close()


def _link_due_asked(link: Link) -> float:
    """The link's next due asked of each part in turn (what ``next_due_s`` keeps as numbers)."""
    due = link.commands.next_due_s()
    if link.can_send:
        due = min(due, link._next_hb_out_s)
    if link.state is LinkState.CONNECTED:
        due = min(due, link._lost_at_s, link._stream_check.due_s)
    if link._identify_by_s is not None:
        due = min(due, link._identify_by_s)
    return due


def _app_due_asked(app: Companion) -> float:
    """The companion's next due asked of each part in turn."""
    link = app.link
    due = _link_due_asked(link)
    if app.cfg.status_rate_hz > 0.0 and link.can_send and link.state is LinkState.CONNECTED:
        due = min(due, app._next_status_s)
    if app.telemetry.enabled:
        due = min(due, app._next_zenoh_status_s)
    if app._param_retry_at_s is not None:
        due = min(due, app._param_retry_at_s)
    if app.cfg.duration_s is not None and app._start_s is not None:
        due = min(due, app._start_s + app.cfg.duration_s)
    return due


def _fly_schedule_flight(each_round: Callable[[Companion], None],
                         every_round: bool = False) -> list[list[bytes]]:
    """A flight through connect, an identification, a command in flight and acked, a loss and
    a reconnect, one 100 Hz frame per round; ``each_round(app)`` after every round. Returns what
    the companion sent in each round. ``every_round``: the link's timed work and the companion's
    tail run at every round, whatever the kept schedule says (what the loop did before it kept
    one)."""
    clock = FakeClock(20.0)
    conn = DatagramConnection()
    ap = FakeAutopilot()
    link = Link("fake", PELICAN, LinkConfig(stream_check_window_s=0.05), clock=clock, connection=conn)
    app = Companion(AppConfig(master="fake", vehicle="pelican"), PELICAN, link=link)
    if every_round:
        link_reschedule, app_reschedule = link._reschedule, app._reschedule

        def link_always() -> None:
            link_reschedule()
            link._timed_due_s = -math.inf

        def app_always() -> None:
            app_reschedule()
            app._tail_due_s = -math.inf

        link._reschedule = link_always  # type: ignore[method-assign]
        app._reschedule = app_always  # type: ignore[method-assign]
        link_always()
        app_always()
    sent: list[list[bytes]] = []
    period_ms = 10

    def step() -> None:
        n = len(conn.written)
        app.step(timeout_s=0.0)
        sent.append(conn.written[n:])
        each_round(app)

    def rounds(t0_ms: int, n: int) -> None:
        for k in range(n):
            t_ms = t0_ms + k * period_ms
            clock.t = 20.0 + t_ms / 1000.0
            if k % 100 == 0:
                conn.chunks.append(ap.heartbeat())
            conn.chunks.append(b"".join(ap.frame(t_ms)))
            step()

    try:
        conn.chunks.append(ap.heartbeat() + ap.autopilot_version())
        step()
        rounds(10, 300)  # connected, identified, the stream check's two looks
        link.commands.submit(mavftc.MAV_CMD_NAV_LAND, (), 1, 1, clock.t)  # from outside the link
        assert link.commands.in_flight()
        each_round(app)
        rounds(3010, 100)  # its retries
        conn.chunks.append(ap.ack(mavftc.MAV_CMD_NAV_LAND))
        rounds(4010, 100)
        for _ in range(4):  # silence: the loss
            clock.t += 1.0
            step()
        assert link.state is LinkState.LOST
        rounds(9010, 200)  # the HEARTBEAT again: reconnected
        assert link.state is LinkState.CONNECTED
    finally:
        app.close()
    return sent


def test_the_kept_schedule_is_what_asking_each_part_gives() -> None:
    """At every round of the flight, the schedule kept as numbers equals asking each part (the
    stream check looks sooner than the next HEARTBEAT, so a missed change of its look shows)."""
    def check(app: Companion) -> None:
        assert app.next_due_s() == _app_due_asked(app)
        assert app.link.next_due_s() == _link_due_asked(app.link)

    _fly_schedule_flight(check)


def test_the_kept_schedule_sends_what_running_everything_every_round_sends() -> None:
    """The link's timed work and the companion's tail (HEARTBEAT, command retries, FTC_STATUS,
    the parameters' retry, the flush) skipped while the kept schedule says nothing is due: the
    same bytes go out in the same rounds as when all of it runs at every round."""
    kept = _fly_schedule_flight(lambda app: None)
    every = _fly_schedule_flight(lambda app: None, every_round=True)
    assert sum(map(len, every)) > 20  # HEARTBEATs, FTC_STATUS, the command and its retries
    assert kept == every


def test_the_connect_moves_the_schedule_to_the_stream_checks_first_look() -> None:
    """No plugins, nothing in flight: the HEARTBEAT that connects schedules the stream check's
    first look (sooner than the next HEARTBEAT out) by itself."""
    clock = FakeClock(5.0)
    conn = DatagramConnection()
    link = Link("fake", PELICAN, LinkConfig(stream_check_window_s=0.05), clock=clock, connection=conn)
    link.poll(timeout_s=0.0)  # the first HEARTBEAT out: the next at 6.0
    clock.t = 5.25
    conn.chunks.append(FakeAutopilot().heartbeat())
    link.poll(timeout_s=0.0)
    assert link.state is LinkState.CONNECTED
    assert link.next_due_s() == _link_due_asked(link) == 5.25 + 0.05
