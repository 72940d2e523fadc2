"""The stream schedule's calendar lists what a pass over every stream lists, in the same order,
and moves each stream on by the same rule: the reference below is that pass."""

from __future__ import annotations

import random

from companion.mavlink.dialect import mavftc as C
from sitl.telemetry import DEFAULT_RATES_HZ, NEVER_US, StreamScheduler

#: the control period of the shipped scenarios [µs]
CONTROL_US = 2000
OUTPUT_HZ = 100.0


class PassOverEveryStream:
    """The reference: every stream looked at at every call."""

    def __init__(self, sched: StreamScheduler) -> None:
        self.sched = sched
        self.next_us = dict.fromkeys(sched.interval_us, 0)

    def set_interval(self, msg_id: int, now_us: int) -> None:
        iv = self.sched.interval_us[msg_id]
        self.next_us[msg_id] = -(-now_us // iv) * iv if iv > 0 else 0

    def due(self, now_us: int) -> tuple[list[int], int, int]:
        out = []
        first = NEVER_US
        for m, iv in self.sched.interval_us.items():
            if iv > 0:
                nxt = self.next_us[m]
                if nxt <= now_us:
                    out.append(m)
                    nxt += iv
                    if nxt <= now_us:
                        nxt = (now_us // iv + 1) * iv
                    self.next_us[m] = nxt
                first = min(first, nxt)
        mask = 0
        for m, iv in self.sched.interval_us.items():
            if iv > 0 and self.next_us[m] == first:
                mask |= self.sched.bit[m]
        return out, first, mask


def test_the_calendar_lists_and_moves_on_what_a_pass_over_every_stream_does() -> None:
    rng = random.Random(14)
    rates = {m: (OUTPUT_HZ if hz is None else hz) for m, hz in DEFAULT_RATES_HZ.items()}
    sched = StreamScheduler(rates, CONTROL_US)
    ref = PassOverEveryStream(sched)
    ids = [m for m in rates if m != C.MAVLINK_MSG_ID_HEARTBEAT]  # its interval has bounds of its own
    now_us = 0
    changed = 0
    for _ in range(20000):
        if rng.random() < 0.01:
            # an interval on the grid, off it, off, or the default, at a time off the grid too
            m = rng.choice(ids)
            iv = rng.choice([-1, 0, 10_000, 47_000, 333_333, 2_000])
            assert sched.set_interval_us(m, iv, now_us) is None
            ref.set_interval(m, now_us)
            changed += 1
        listed = [m for m, _ in sched.due(now_us)]
        out, first, mask = ref.due(now_us)
        assert listed == out
        assert (sched.next_due_us, sched.next_due_mask) == (first, mask)
        # on to the next due time, or past it (a late loop), or a control tick before it
        step = rng.choice([0, 1, CONTROL_US, 3 * CONTROL_US + 7])
        now_us = max(now_us + 1, sched.next_due_us + step - CONTROL_US) if step else sched.next_due_us
    assert changed > 100


def test_a_one_shot_request_makes_the_next_look_a_general_one() -> None:
    sched = StreamScheduler({C.MAVLINK_MSG_ID_ATTITUDE: 100.0}, CONTROL_US)
    sched.due(0)
    assert sched.next_due_us == 10_000 and sched.next_due_mask == sched.bit[C.MAVLINK_MSG_ID_ATTITUDE]
    assert sched.request_once(C.MAVLINK_MSG_ID_ATTITUDE) is None
    assert sched.next_due_us == 0 and sched.next_due_mask == 0
    assert sched.due(2000) == [(C.MAVLINK_MSG_ID_ATTITUDE, 0.0)]
    assert sched.next_due_us == 10_000


def test_advancing_the_due_streams_moves_them_on_as_listing_them_does() -> None:
    rng = random.Random(15)
    rates = {m: (OUTPUT_HZ if hz is None else hz) for m, hz in DEFAULT_RATES_HZ.items()}
    listing = StreamScheduler(rates, CONTROL_US)
    advancing = StreamScheduler(rates, CONTROL_US)
    ids = [m for m in rates if m != C.MAVLINK_MSG_ID_HEARTBEAT]
    now_us = 0
    skipped = 0
    for _ in range(5000):
        if rng.random() < 0.01:
            m = rng.choice(ids)
            iv = rng.choice([-1, 0, 10_000, 47_000, 2_000])
            for s in (listing, advancing):
                assert s.set_interval_us(m, iv, now_us) is None
        if rng.random() < 0.01:
            for s in (listing, advancing):
                assert s.request_once(C.MAVLINK_MSG_ID_ATTITUDE) is None
        listing.due(now_us)
        advancing.advance_due(now_us)
        assert advancing.next_due_us == listing.next_due_us
        assert advancing.next_due_mask == listing.next_due_mask
        assert advancing.next_us == listing.next_us
        # mostly the due time itself (what the frame-only wake passes), sometimes past it
        late = rng.random() < 0.1
        skipped += late
        now_us = max(now_us + 1, listing.next_due_us + (CONTROL_US if late else 0))
    assert skipped > 100
