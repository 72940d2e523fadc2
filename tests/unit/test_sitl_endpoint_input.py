"""The SITL link's input path: a time budget per poll, and packets not ours dropped unread."""

from __future__ import annotations

import socket
from collections.abc import Iterator

import pytest

from companion.mavlink.dialect import mavftc as C
from sitl.links import Link

N_DATAGRAMS = 50
Fixture = tuple[Link, socket.socket, C.MAVLink]


@pytest.fixture
def link_and_sender() -> Iterator[Fixture]:
    link = Link("udpin:127.0.0.1:0", 1, 1)
    port = link.conn.port.getsockname()[1]
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx.connect(("127.0.0.1", port))
    enc = C.MAVLink(None, srcSystem=255, srcComponent=190)
    try:
        yield link, tx, enc
    finally:
        tx.close()
        link.close()


class StepClock:
    """A clock that moves ``step_s`` at every reading: every read costs ``step_s``."""

    def __init__(self, step_s: float) -> None:
        self.t_s = 0.0
        self.step_s = step_s

    def __call__(self) -> float:
        self.t_s += self.step_s
        return self.t_s


def test_a_poll_stops_at_its_time_budget_not_a_count(link_and_sender: Fixture) -> None:
    link, tx, enc = link_and_sender
    for _ in range(N_DATAGRAMS):
        tx.send(C.MAVLink_heartbeat_message(C.MAV_TYPE_GCS, C.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3).pack(enc))
    clock = StepClock(1.0)
    got = link.receive(deadline_s=3.5, clock=clock)  # readings at 1, 2, 3, 4: the 4th is past it
    assert len(got) == 4 and link.stats.budget_hits == 1
    rest = link.receive(deadline_s=1e9, clock=clock)  # no deadline in reach: until the socket is empty
    assert len(rest) == N_DATAGRAMS - 4 and link.stats.budget_hits == 1


def test_a_late_poll_still_reads_one_datagram(link_and_sender: Fixture) -> None:
    link, tx, enc = link_and_sender
    tx.send(C.MAVLink_heartbeat_message(C.MAV_TYPE_GCS, C.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3).pack(enc))
    assert len(link.receive(deadline_s=-1.0, clock=StepClock(1.0))) == 1


def test_packets_of_unwanted_ids_are_dropped_unread(link_and_sender: Fixture) -> None:
    link, tx, enc = link_and_sender
    link.wanted = frozenset({C.MAVLINK_MSG_ID_COMMAND_LONG})
    att = C.MAVLink_attitude_message(1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0).pack(enc)
    cmd = C.MAVLink_command_long_message(1, 1, C.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                         1, 0, 0, 0, 0, 0, 0).pack(enc)
    tx.send(att + cmd + att)  # one datagram: only the command is decoded
    tx.send(att)
    tx.send(att + b"\xfd\x09junk")  # a tail that does not frame still reaches the parser
    got = link.receive(deadline_s=1e9)
    types = [m.get_type() for m in got]
    assert types.count("COMMAND_LONG") == 1 and "ATTITUDE" not in types
    assert link.stats.dropped_unread == 4
    assert link.stats.truncated == 1  # the cut-short tail, seen by the parser
