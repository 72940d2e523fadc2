"""Link over real UDP on loopback (ephemeral ports): announce, find the autopilot, request
streams, command retries with incremented confirmation, link loss on the wall clock."""

from __future__ import annotations

import socket
import time
from collections.abc import Iterator
from typing import Any

import pytest
from link_fakes import FakeAutopilot, FakeClock, free_udp_socket, parse_all

from companion.adapters.base import CommandConfig, CommandOutcome
from companion.link import Link, LinkConfig, LinkState, PollResult
from companion.link.records import DEFAULT_SILENCE_TIMEOUT_S
from companion.mavlink.dialect import mavftc
from companion.model.vehicle import load_profile

PELICAN = load_profile("pelican")


@pytest.fixture
def autopilot_socket() -> Iterator[socket.socket]:
    s = free_udp_socket()
    try:
        yield s
    finally:
        s.close()


def open_link(sock: socket.socket, **kw: Any) -> Link:
    port = sock.getsockname()[1]
    clock = kw.pop("clock", time.monotonic)
    return Link(f"udpout:127.0.0.1:{port}", PELICAN, LinkConfig(**kw), clock=clock)


def recv_messages(sock: socket.socket, timeout_s: float = 1.0) -> tuple[list[Any], Any]:
    sock.settimeout(timeout_s)
    data, addr = sock.recvfrom(65536)
    return parse_all(data), addr


def pump(link: Link, seconds: float) -> PollResult:
    out = PollResult()
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        r = link.poll(timeout_s=0.01)
        out.samples += r.samples
        out.events += r.events
        out.messages += r.messages
    return out


def test_announces_itself_as_onboard_controller(autopilot_socket: socket.socket) -> None:
    link = open_link(autopilot_socket)
    try:
        link.poll(timeout_s=0.0)
        autopilot_socket.settimeout(1.0)
        data, _ = autopilot_socket.recvfrom(65536)
        assert data[0] == 0xFD  # MAVLink 2
        msgs = parse_all(data)
        hb = [m for m in msgs if m.get_type() == "HEARTBEAT"]
        assert hb, msgs
        assert hb[0].type == mavftc.MAV_TYPE_ONBOARD_CONTROLLER
        assert hb[0].autopilot == mavftc.MAV_AUTOPILOT_INVALID
        assert hb[0].get_srcComponent() == 191 and hb[0].get_srcSystem() == 1
    finally:
        link.close()


def test_finds_autopilot_and_makes_samples(autopilot_socket: socket.socket) -> None:
    ap = FakeAutopilot()
    link = open_link(autopilot_socket)
    try:
        link.poll(timeout_s=0.0)
        _, addr = recv_messages(autopilot_socket)
        autopilot_socket.sendto(ap.heartbeat() + b"".join(ap.frame(1000)), addr)
        out = pump(link, 0.2)
        assert link.autopilot is not None and link.autopilot.autopilot == mavftc.MAV_AUTOPILOT_GENERIC
        assert [s.t_boot_ms for s in out.samples] == [1000]
    finally:
        link.close()


def test_requests_missing_streams_and_retries_with_confirmation(autopilot_socket: socket.socket) -> None:
    """The fake autopilot ignores each command's first send; the link's retry carries confirmation 1."""
    ap = FakeAutopilot()
    link = open_link(autopilot_socket, stream_check_window_s=0.1)
    link.commands.config = CommandConfig(retry_interval_s=0.05, max_attempts=4)
    seen: list[tuple[int, int, float]] = []
    try:
        link.poll(timeout_s=0.0)
        _, addr = recv_messages(autopilot_socket)
        autopilot_socket.sendto(ap.heartbeat(), addr)
        autopilot_socket.settimeout(0.01)
        end = time.monotonic() + 1.5
        while time.monotonic() < end and len({c for c, _, _ in seen if _ == 1}) < 3:
            link.poll(timeout_s=0.005)
            try:
                data, addr = autopilot_socket.recvfrom(65536)
            except TimeoutError:
                continue
            for m in parse_all(data):
                if m.get_type() == "COMMAND_LONG":
                    assert m.command == mavftc.MAV_CMD_SET_MESSAGE_INTERVAL
                    seen.append((int(m.param1), m.confirmation, m.param2))
                    if m.confirmation >= 1:  # drop the first, ack the retry
                        autopilot_socket.sendto(ap.ack(m.command), addr)
                elif m.get_type() == "HEARTBEAT":
                    autopilot_socket.sendto(ap.heartbeat(), addr)
        pump(link, 0.1)
        requested = {mid for mid, conf, _ in seen if conf == 0}
        assert requested == {mavftc.MAVLINK_MSG_ID_ATTITUDE, mavftc.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                             mavftc.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW}
        assert all(iv == pytest.approx(1e6 / 100.0) for _, _, iv in seen)
        assert {conf for _, conf, _ in seen} >= {0, 1}
        acks = [e for e in link.commands.pop_events() if e.kind == "ack"]
        assert [e.result for e in acks] == [CommandOutcome.ACCEPTED] * 3
    finally:
        link.close()


def test_command_gives_up_after_n(autopilot_socket: socket.socket) -> None:
    link = open_link(autopilot_socket)
    link.commands.config = CommandConfig(retry_interval_s=0.03, max_attempts=3)
    results: list[CommandOutcome] = []
    try:
        link.commands.submit(mavftc.MAV_CMD_NAV_LAND, (), 1, 1, link.now_s, on_done=results.append)
        pump(link, 0.3)
        assert results == [CommandOutcome.NO_ACK]
        kinds = [(e.kind, e.attempt) for e in link.commands.pop_events()]
        assert kinds == [("command", 0), ("command", 1), ("command", 2), ("ack", 3)]
        confirmations = []
        autopilot_socket.settimeout(0.05)
        while True:
            try:
                data, _ = autopilot_socket.recvfrom(65536)
            except TimeoutError:
                break
            confirmations += [m.confirmation for m in parse_all(data) if m.get_type() == "COMMAND_LONG"]
        assert confirmations == [0, 1, 2]
    finally:
        link.close()


def test_silent_autopilot_lost_within_2_s_of_wall_clock(autopilot_socket: socket.socket) -> None:
    """Live link: the autopilot going silent (a killed SITL) has no timestamps, so the timer is
    the wall clock; nothing at all for the silence timeout (< 2 s) is a loss."""
    ap = FakeAutopilot()
    clock = FakeClock()
    link = open_link(autopilot_socket, clock=clock)
    try:
        link.poll(timeout_s=0.0)
        _, addr = recv_messages(autopilot_socket)
        autopilot_socket.sendto(ap.heartbeat() + b"".join(ap.frame(100)), addr)
        out = pump(link, 0.1)
        assert link.state is LinkState.CONNECTED and len(out.samples) == 1
        clock.t += DEFAULT_SILENCE_TIMEOUT_S - 0.05
        assert [e for e in link.poll(timeout_s=0.0).events if e.kind == "link"] == []
        clock.t += 0.1
        ev = [e for e in link.poll(timeout_s=0.0).events if e.kind == "link"]
        assert [e.detail["state"] for e in ev] == ["lost"] and ev[0].t_boot_ms == 100
        assert ev[0].detail["rule"] == "silence" and DEFAULT_SILENCE_TIMEOUT_S < 2.0
        # telemetry without a heartbeat while lost: withheld
        autopilot_socket.sendto(b"".join(ap.frame(200)), addr)
        assert pump(link, 0.1).samples == [] and link.stats.while_lost == 1
        autopilot_socket.sendto(ap.heartbeat() + b"".join(ap.frame(300)), addr)
        out = pump(link, 0.1)
        assert [e.detail["state"] for e in out.events if e.kind == "link"] == ["reconnected"]
        assert [s.t_boot_ms for s in out.samples] == [300]
    finally:
        link.close()


def test_dry_run_sends_nothing(autopilot_socket: socket.socket) -> None:
    link = open_link(autopilot_socket, dry_run=True)
    try:
        pump(link, 0.1)
        link.commands.submit(mavftc.MAV_CMD_NAV_LAND, (), 1, 1, link.now_s)
        autopilot_socket.settimeout(0.2)
        with pytest.raises(TimeoutError):
            autopilot_socket.recvfrom(65536)
        assert [e.result for e in link.commands.pop_events() if e.kind == "ack"] == [CommandOutcome.NOT_SENT]
    finally:
        link.close()
