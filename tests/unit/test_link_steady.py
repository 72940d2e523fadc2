"""The steady datagram path (companion/link/steady.py) against the general one: the same datagrams
through a link with it and one without give the same samples (values and types), counters,
events, stream counts and tlog bytes, and the steady path takes the steady frames."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from link_fakes import DatagramConnection, FakeAutopilot, FakeClock

from companion.link import Link, LinkConfig, PollResult
from companion.link.link import STEADY_REFUSALS_BEFORE_BACKOFF, STEADY_RETRY_EVERY
from companion.link.steady import SteadyPath
from companion.mavlink.dialect import mavftc
from companion.mavlink.framer import iter_packets
from companion.model.jit import JIT_ACTIVE
from companion.model.vehicle import load_profile
from companion.outputs import TlogWriter

PELICAN = load_profile("pelican")
WALL0_S = 1.7e9
#: the autopilot's clock at the first frame: far enough from 0 that the jump back to it is a reboot
T0_MS = 100_000
#: Every this many datagrams the test reads the assembler's state (the steady path hands it back)
STATE_EVERY = 37
#: At this datagram the thrust scale changes (a hover calibration)
RESCALE_AT = 250
THRUST_SCALE = 1.07
pytestmark = pytest.mark.skipif(not JIT_ACTIVE, reason="the steady path is compiled")


class _Sitl(FakeAutopilot):
    """One datagram per control period as the project's SITL sends it."""

    def esc(self, t_ms: int, rpm: tuple[int, ...] = (6000, -6100, 6050, -5990)) -> bytes:
        return self.pack(mavftc.MAVLink_esc_status_message(0, t_ms * 1000, list(rpm), [0.0] * 4, [0.0] * 4))

    def truth(self, t_ms: int) -> bytes:
        return self.pack(mavftc.MAVLink_ftc_sim_truth_message(
            t_ms * 1000, t_ms, [0.0] * 4, 4, [0.0] * 8, [1.0] * 8, [0.0] * 3, [0.0] * 3, [0.0] * 3, 0))

    def period(self, t_ms: int, k: int, pwm: tuple[float, ...] | None = None, **kw: Any) -> bytes:
        w = 0.01 * math.sin(0.1 * k)
        pwm = pwm or (1500.0 + 40.0 * w, 1510.0, 1495.5 - 30.0 * w, 1502.25)
        yaw = kw.get("yaw", 3.1415 if k % 7 == 0 else -3.1415 if k % 7 == 1 else 0.3 * w)
        parts = [self.esc(t_ms) if kw.get("esc", True) else b"",
                 self.attitude(t_ms, kw.get("rpy", (w, -2 * w, yaw)), (0.1 * w, -w, 0.0)),
                 self.position(t_ms, kw.get("xyz", (1.0 + w, -2.0, -10.0 + w)), (0.0, w, 0.0)),
                 self.servo(t_ms, [int(v) for v in pwm]), self.actuators(t_ms, pwm), self.truth(t_ms)]
        return b"".join(parts)


def _datagrams() -> Iterator[bytes]:
    """Steady frames with every irregularity the general path judges between them."""
    ap, other = _Sitl(), _Sitl(system_id=9)
    yield ap.heartbeat()
    t = T0_MS
    for k in range(400):
        t += 9 + k % 3  # 9, 10, 11 ms: the nominal period follows the spacing
        d = ap.period(t, k)
        if k == 50:
            yield ap.heartbeat() + d  # a HEARTBEAT inside a frame's datagram
        elif k == 60:
            yield d
            yield d  # a duplicate datagram
        elif k == 70:
            t += 200  # a gap
            yield ap.period(t, k)
        elif k == 80:
            yield ap.period(t, k, rpy=(math.nan, 0.0, 0.0))  # non-finite
        elif k == 90:
            bad = bytearray(d)
            bad[len(ap.esc(t)) + 12] ^= 0x55  # a byte of the ATTITUDE's payload: its CRC fails
            yield bytes(bad)
        elif k == 100:
            yield other.period(t, k)  # another system's frame
            yield d
        elif k == 110:
            yield d + b"\xfe\x09garbage"  # bytes after the frame (pymavlink's parser judges them)
        elif k == 120:
            cut = len(ap.esc(t)) + len(ap.attitude(t)) + len(ap.position(t))
            yield d[:cut]  # a frame over two datagrams
            yield d[cut:]
        elif k == 130:
            yield ap.period(t, k, pwm=(1500.0, 9000.0, 1500.0, 1500.0))  # no ESC command
        elif k == 150:
            t = 5  # a reboot
            yield ap.period(t, k)
        elif 200 <= k < 215:
            yield ap.period(t, k, esc=False)  # the ESCs' speeds age out of the samples
        elif k == 350:
            yield ap.period(t - 30, k)  # out of order (it opens the reorder buffer: the last case)
            break
        else:
            yield d
    for k in range(20):  # after the buffer opened: the general path throughout
        t += 10
        yield ap.period(t, k)


def _run(tmp_path: Path, name: str, steady: bool, datagrams: list[bytes]) -> tuple[Any, ...]:
    conn = DatagramConnection()
    tlog = TlogWriter(tmp_path / f"{name}.tlog")
    wall = iter(WALL0_S + 0.01 * k for k in range(10 ** 6))
    link = Link("fake", PELICAN, LinkConfig(), connection=conn, clock=FakeClock(0.0),
                wall_clock=lambda: next(wall), on_packets=tlog.write_packets,
                on_records=tlog if steady else None)
    taken: list[int] = []
    if steady:
        path = link._steady
        assert isinstance(path, SteadyPath)
        take = path.take

        def counted(*args: Any) -> int:
            n = take(*args)
            taken.append(n)
            return n

        path.take = counted  # type: ignore[method-assign]
    else:
        assert link._steady is None
    out = PollResult()
    states = []
    for k, d in enumerate(datagrams):
        if k == RESCALE_AT:
            link.set_thrust_scale(THRUST_SCALE)  # the kernel's constants follow the PWM map's
        conn.chunks.append(d)
        r = link.poll(max_messages=50, timeout_s=0.0)
        out.samples += r.samples
        out.events += r.events
        if k % STATE_EVERY == 0:  # the state handed back mid-run, and lent again
            states.append(_state(link))
    tlog.close()
    samples = [tuple((type(v), v if not isinstance(v, tuple) else tuple((type(x), x) for x in v)) for v in s)
               for s in out.samples]
    streams = (link._streams.first_ms, link._streams.last_ms, link._streams.count)
    stats = dataclasses.replace(link.stats, input_budget_hits=0)  # real time (a first call's cost)
    return samples, (stats, _state(link), states), [(e.kind, e.t_boot_ms, e.detail) for e in out.events], \
        streams, (tmp_path / f"{name}.tlog").read_bytes(), taken


def _state(link: Link) -> tuple[Any, ...]:
    """The assembler's state, every value of its type (the steady path's handed back first)."""
    if link._steady is not None:
        link._steady.hand_back()
    asm = link._asm
    state = (asm._period_ms, asm._last_sample_ms, asm.t_latest_ms, asm._pos_t_ms, asm._act_t_ms,
             tuple(asm._esc_rad_s), tuple(asm._esc_t_ms), asm._pos, asm._vel, asm._omega_sq)
    return tuple((type(v), v if not isinstance(v, tuple) else tuple((type(x), x) for x in v)) for v in state)


def test_the_steady_path_gives_the_general_paths_results(tmp_path: Path) -> None:
    datagrams = list(_datagrams())
    general = _run(tmp_path, "general", False, datagrams)
    fast = _run(tmp_path, "steady", True, datagrams)
    assert fast[0] == general[0]  # the samples, every value of its type
    assert fast[1] == general[1]  # every counter, the assembler's state at the end
    assert fast[2] == general[2]  # the events (gap, reboot)
    assert fast[3] == general[3]  # the stream counts
    assert fast[4] == general[4]  # the tlog, byte for byte
    taken = fast[5]
    assert sum(1 for n in taken if n) >= 300  # the steady frames went the compiled way
    assert sum(1 for n in taken if not n) >= 8  # and each irregular one the general way
    st = general[1][0]
    # the run did meet what it means to: a gap, a reboot, drops of each kind, another source
    assert st.gaps >= 1 and st.reboots == 1 and st.duplicate >= 1 and st.non_finite == 1
    assert st.unknown >= 1 and st.not_autopilot >= 1 and st.invalid_field == 1 and st.out_of_order >= 1
    assert st.samples > 350
    speeds = [s[-1][1] for s in general[0]]
    assert any(v is None for v in speeds) and sum(1 for v in speeds if v is not None) > 300


def test_without_a_tlog_hook_for_its_records_the_link_takes_the_general_path(tmp_path: Path) -> None:
    tlog = TlogWriter(tmp_path / "t.tlog")
    link = Link("fake", PELICAN, LinkConfig(), connection=DatagramConnection(), on_packets=tlog.write_packets)
    assert link._steady is None  # its records would be missing from the tlog
    tlog.close()
    assert Link("fake", PELICAN, LinkConfig(), connection=DatagramConnection())._steady is not None


def test_an_autopilot_that_sends_a_message_per_datagram_is_seldom_asked(tmp_path: Path) -> None:
    """ArduPilot and PX4 send each message in its own datagram: after a few refusals the steady
    path is asked only now and then (its refusal costs a compiled call), and once whole frames
    come it takes them again; the results are the general path's throughout."""
    ap = _Sitl()
    datagrams = [ap.heartbeat()]
    t = T0_MS
    for k in range(300):
        t += 10
        frame = ap.period(t, k)
        datagrams += [frame[p.start:p.end] for p in iter_packets(frame)]
    for k in range(200):
        t += 10
        datagrams.append(ap.period(t, k))
    general = _run(tmp_path, "general", False, datagrams)
    fast = _run(tmp_path, "steady", True, datagrams)
    assert fast[:5] == general[:5]
    taken = fast[5]
    per_message = 300 * 6
    assert len(taken) <= STEADY_REFUSALS_BEFORE_BACKOFF + per_message // STEADY_RETRY_EVERY + 1 + 200
    assert sum(1 for n in taken if n) >= 200 - STEADY_RETRY_EVERY
