"""Link: what it trusts: signing, the autopilot's source address, heartbeat sanity, a stale
landed state after a loss, the heartbeat's pace, and samples kept under jitter."""

from __future__ import annotations

import random
from typing import Any

from link_fakes import AUTOPILOT_ADDR, DatagramConnection, FakeAutopilot, FakeClock

from companion.link import Link, LinkConfig, LinkState, PollResult
from companion.mavlink.dialect import mavftc
from companion.mavlink.framer import iter_packets
from companion.mavlink.signing import Signer, Verifier, key_from_passphrase
from companion.model.vehicle import load_profile
from tools.chaos import ChaosSpec, Direction, decisions

PROFILE = load_profile("pelican")
KEY = key_from_passphrase("trust me")
OTHER_KEY = key_from_passphrase("not the key")
FORGER_ADDR = ("127.0.0.1", 40000)


def _link(config: LinkConfig, clock: FakeClock | None = None) -> tuple[Link, DatagramConnection]:
    conn = DatagramConnection()
    return Link("udpin:fake", PROFILE, config, connection=conn, clock=clock or FakeClock()), conn


def _pump(link: Link, conn: DatagramConnection) -> PollResult:
    out = PollResult()
    while conn.chunks:
        r = link.poll(max_messages=50, timeout_s=0.0)
        out.samples += r.samples
        out.events += r.events
        out.messages += r.messages
    return out


def _signed(signer: Signer, packets: list[bytes]) -> bytes:
    return b"".join(signer.sign(p) for p in packets)


# -- signing ------------------------------------------------------------------------------
def test_signed_link_uses_only_verified_packets_and_counts_the_rest() -> None:
    ap = FakeAutopilot()
    good, bad = Signer(KEY, 0), Signer(OTHER_KEY, 0)
    link, conn = _link(LinkConfig(dry_run=True, signing_key=KEY))
    conn.chunks = [_signed(good, [ap.heartbeat()]), _signed(good, ap.frame(100))]
    conn.chunks += [b"".join(ap.frame(110))]  # unsigned: 3 drops
    conn.chunks += [_signed(bad, ap.frame(120))]  # wrong key: 3 drops
    replay = _signed(good, ap.frame(130))
    conn.chunks += [replay, replay]  # the second copy is a replay: 3 drops
    conn.chunks += [_signed(good, ap.frame(140))]
    out = _pump(link, conn)
    assert [s.t_boot_ms for s in out.samples] == [100, 130, 140]
    assert link.verifier is not None
    st = link.verifier.stats
    assert (st.unsigned, st.bad_signature, st.replayed) == (3, 3, 3)
    assert link.stats.signing_dropped == 9
    assert "trust me" not in repr(link.config) and KEY.hex() not in repr(link.config)


def test_unsigned_forged_heartbeat_is_not_the_autopilot() -> None:
    forger = FakeAutopilot(150, 1)
    link, conn = _link(LinkConfig(dry_run=True, signing_key=KEY))
    conn.chunks = [forger.heartbeat()] + [b"".join(forger.frame(100))]
    _pump(link, conn)
    assert link.autopilot is None and link.state is LinkState.WAITING


def test_everything_sent_is_signed_with_one_signer() -> None:
    ap = FakeAutopilot()
    signer = Signer(KEY, 0)
    link, conn = _link(LinkConfig(signing_key=KEY))
    conn.chunks = [_signed(signer, [ap.heartbeat()])]
    _pump(link, conn)
    link.send(mavftc.MAVLink_statustext_message(mavftc.MAV_SEVERITY_INFO, b"hello"))
    assert len(conn.written) >= 2
    check = Verifier(KEY)
    stamps = []
    for buf in conn.written:
        (p,) = list(iter_packets(buf))
        assert p.signed and check.check(buf, p).accepted
        stamps.append(int.from_bytes(buf[p.end - 12:p.end - 6], "little"))
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)
    # the receiving end (pymavlink, its signing off) decodes them
    mav = mavftc.MAVLink(None)
    assert [m.get_type() for m in mav.parse_buffer(b"".join(conn.written)) or []][-1] == "STATUSTEXT"


def test_signed_fast_decode_equals_unsigned() -> None:
    ap1, ap2 = FakeAutopilot(), FakeAutopilot()
    signer = Signer(KEY, 0)
    a, ca = _link(LinkConfig(dry_run=True, signing_key=KEY))
    b, cb = _link(LinkConfig(dry_run=True))
    rng = random.Random(3)
    for k in range(20):
        kw: dict[str, Any] = {"rpy": tuple(rng.uniform(-1, 1) for _ in range(3)),
                              "xyz": tuple(rng.uniform(-5, 5) for _ in range(3))}
        t = 100 + 10 * k
        if k == 0:
            ca.chunks.append(_signed(signer, [ap1.heartbeat()]))
            cb.chunks.append(ap2.heartbeat())
        ca.chunks.append(_signed(signer, ap1.frame(t, **kw)))
        cb.chunks.append(b"".join(ap2.frame(t, **kw)))
    sa, sb = _pump(a, ca).samples, _pump(b, cb).samples
    assert len(sa) == len(sb) == 20 and sa == sb


# -- source binding and heartbeat sanity ----------------------------------------------------
def test_bind_source_drops_the_autopilots_ids_from_elsewhere() -> None:
    ap = FakeAutopilot()
    forged = FakeAutopilot()  # same ids, another address
    link, conn = _link(LinkConfig(dry_run=True, bind_source=True))
    conn.chunks = [ap.heartbeat(), b"".join(ap.frame(100)), b"".join(forged.frame(105)),
                   forged.heartbeat(), b"".join(ap.frame(110))]
    conn.sources = [AUTOPILOT_ADDR, AUTOPILOT_ADDR, FORGER_ADDR, FORGER_ADDR, AUTOPILOT_ADDR]
    out = _pump(link, conn)
    assert [s.t_boot_ms for s in out.samples] == [100, 110]
    assert link.stats.foreign_source == 4


def test_without_bind_source_forged_frames_are_taken() -> None:
    ap, forged = FakeAutopilot(), FakeAutopilot()
    link, conn = _link(LinkConfig(dry_run=True))
    conn.chunks = [ap.heartbeat(), b"".join(ap.frame(100)), b"".join(forged.frame(105))]
    conn.sources = [AUTOPILOT_ADDR, AUTOPILOT_ADDR, FORGER_ADDR]
    assert [s.t_boot_ms for s in _pump(link, conn).samples] == [100, 105]


def _heartbeat(ap: FakeAutopilot, vehicle_type: int, autopilot: int) -> bytes:
    return ap.pack(mavftc.MAVLink_heartbeat_message(vehicle_type, autopilot, 0, 0,
                                                    mavftc.MAV_STATE_ACTIVE, 3))


def test_heartbeat_of_an_invalid_type_or_system_0_is_never_the_autopilot() -> None:
    link, conn = _link(LinkConfig(dry_run=True))
    fuzz = FakeAutopilot(150, 174)
    conn.chunks = [_heartbeat(fuzz, 200, mavftc.MAV_AUTOPILOT_GENERIC),  # MAV_TYPE 200: no such type
                   _heartbeat(fuzz, mavftc.MAV_TYPE_QUADROTOR, 77),  # no such autopilot
                   _heartbeat(FakeAutopilot(0, 1), mavftc.MAV_TYPE_QUADROTOR, mavftc.MAV_AUTOPILOT_GENERIC)]
    _pump(link, conn)
    assert link.autopilot is None and link.stats.invalid_heartbeat == 3
    conn.chunks = [FakeAutopilot(1, 1).heartbeat()]
    _pump(link, conn)
    assert link.autopilot is not None and link.autopilot.system_id == 1


def test_landed_state_out_of_its_enum_is_dropped() -> None:
    ap = FakeAutopilot()
    link, conn = _link(LinkConfig(dry_run=True))
    conn.chunks = [ap.heartbeat(), ap.landed(mavftc.MAV_LANDED_STATE_IN_AIR), ap.landed(9)]
    _pump(link, conn)
    assert link.landed_state == mavftc.MAV_LANDED_STATE_IN_AIR and link.stats.invalid_field == 1


# -- a link loss --------------------------------------------------------------------------
def test_stale_on_ground_is_forgotten_after_a_link_loss() -> None:
    """"On ground" from before a loss must not freeze the observers after the reconnect."""
    ap = FakeAutopilot()
    clock = FakeClock()
    link, conn = _link(LinkConfig(dry_run=True), clock)
    conn.chunks = [ap.heartbeat(), ap.landed(mavftc.MAV_LANDED_STATE_ON_GROUND), b"".join(ap.frame(100))]
    out = _pump(link, conn)
    assert out.samples[-1].on_ground is True
    clock.t += 5.0
    link.poll(timeout_s=0.0)
    assert link.state is LinkState.LOST
    conn.chunks = [ap.heartbeat(), b"".join(ap.frame(6000)), b"".join(ap.frame(6010))]
    out = _pump(link, conn)
    assert link.state is LinkState.CONNECTED and out.samples
    assert all(s.on_ground is None for s in out.samples)


# -- the companion's heartbeat ----------------------------------------------------------------
def _heartbeats_out(conn: DatagramConnection) -> int:
    mav = mavftc.MAVLink(None)
    return sum(1 for m in mav.parse_buffer(b"".join(conn.written)) or [] if m.get_type() == "HEARTBEAT")


def test_heartbeat_paced_on_the_autopilots_clock() -> None:
    """Autopilot time running 5x faster than wall time (a SITL at --speedup 5): one heartbeat
    per second of the autopilot's time, not of wall time."""
    ap = FakeAutopilot()
    clock = FakeClock()
    link, conn = _link(LinkConfig(), clock)
    conn.chunks = [ap.heartbeat()]
    _pump(link, conn)
    conn.written.clear()
    for k in range(1000):  # 10 s of autopilot time in 2 s of wall time
        conn.chunks.append(b"".join(ap.frame(10 + 10 * k)))
        if k % 100 == 0:
            conn.chunks.append(ap.heartbeat())
        _pump(link, conn)
        clock.t += 0.002
    assert 9 <= _heartbeats_out(conn) <= 11


def test_heartbeat_on_wall_time_while_nothing_arrives() -> None:
    clock = FakeClock()
    link, conn = _link(LinkConfig(), clock)
    for _ in range(30):  # 3 s, no autopilot at all
        link.poll(timeout_s=0.0)
        clock.t += 0.1
    assert 3 <= _heartbeats_out(conn) <= 4


# -- jitter -----------------------------------------------------------------------------------
JITTER = ChaosSpec(delay_s=0.020, jitter_s=0.050, seed=7)
N_JITTER_FRAMES = 3000
FRAME_PERIOD_MS = 10


def _jittered_samples(window_ms: int) -> tuple[int, Link]:
    """3000 frames at 100 Hz, each message its own datagram, delayed by tools.chaos's decisions
    for 20 ms ± 50 ms; returns the samples kept."""
    ap = FakeAutopilot()
    sends: list[tuple[float, bytes]] = []
    for k in range(N_JITTER_FRAMES):
        t_ms = 1000 + FRAME_PERIOD_MS * k
        if k % 100 == 0:
            sends.append((t_ms / 1000.0, ap.heartbeat()))
        sends += [(t_ms / 1000.0, b) for b in ap.frame(t_ms)]
    arrivals = []
    for (t_s, b), d in zip(sends, decisions(JITTER, Direction.FORWARD, len(sends)), strict=True):
        arrivals += [(t_s + delay, i, b) for i, delay in enumerate(d.delays_s)]
    arrivals.sort(key=lambda a: (a[0], a[1]))
    link, conn = _link(LinkConfig(dry_run=True, reorder_window_ms=window_ms))
    conn.chunks = [b for _, _, b in arrivals]
    kept = len(_pump(link, conn).samples)
    return kept, link


def test_jitter_keeps_95_percent_of_samples_with_the_reorder_window() -> None:
    kept, link = _jittered_samples(window_ms=80)
    assert kept >= 0.95 * N_JITTER_FRAMES, kept
    assert link.stats.reordered > 0
    without, _ = _jittered_samples(window_ms=0)
    assert without < 0.7 * N_JITTER_FRAMES  # what dropping everything out of order loses


# -- field rules ------------------------------------------------------------------------------
def test_pwm_beyond_the_map_and_an_unknown_ack_result_are_dropped() -> None:
    ap = FakeAutopilot()
    link, conn = _link(LinkConfig(dry_run=True))
    garbage = (1500, 65000, 1500, 1500)
    conn.chunks = [ap.heartbeat(), b"".join(ap.frame(100)), b"".join(ap.frame(110, pwm=garbage)),
                   b"".join(ap.frame(120)), ap.ack(mavftc.MAV_CMD_NAV_LAND, result=200)]
    out = _pump(link, conn)
    # 110 is made with the actuator data held from 100: never the garbage clamped to full thrust
    assert [s.t_boot_ms for s in out.samples] == [100, 110, 120]
    assert out.samples[1].omega_sq_cmd_rad2_s2 == out.samples[0].omega_sq_cmd_rad2_s2
    assert link.stats.invalid_field == 2
