"""Link: frame assembly, frame conversion, drops and gaps, from crafted tlogs."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from link_fakes import NAN, FakeAutopilot, flight, write_tlog

from companion.link import Link, LinkConfig, LinkState, PollResult
from companion.mavlink.dialect import mavftc
from companion.model.vehicle import load_profile

PELICAN = load_profile("pelican")
WALL0 = 1.7e9


def replay(path: Path, config: LinkConfig | None = None) -> tuple[Link, PollResult]:
    link = Link(str(path), PELICAN, config)
    out = PollResult()
    while not link.eof:
        r = link.poll(max_messages=50)
        out.samples += r.samples
        out.events += r.events
        out.messages += r.messages
    link.close()
    return link, out


def test_frame_is_converted_to_model_frames(tmp_path: Path) -> None:
    ap = FakeAutopilot()
    recs = [(WALL0, ap.heartbeat())]
    recs += [(WALL0, b) for b in ap.frame(1000, pwm=(1500, 1600, 1500, 1400), rpy=(0.1, 0.2, 0.3),
                                          rates=(0.01, 0.02, 0.03), xyz=(1.0, 2.0, -3.0),
                                          vel=(0.4, 0.5, -0.6))]
    link, out = replay(write_tlog(tmp_path / "a.tlog", recs))
    assert len(out.samples) == 1
    s = out.samples[0]
    assert s.t_boot_ms == 1000
    assert s.position_m == pytest.approx((1.0, -2.0, 3.0))  # NED → NWU
    assert s.velocity_m_s == pytest.approx((0.4, -0.5, 0.6))
    assert s.euler_rad == pytest.approx((0.1, -0.2, -0.3))  # FRD → FLU: pitch, yaw flip
    assert s.rates_rad_s == pytest.approx((0.01, -0.02, -0.03))
    w = s.omega_sq_cmd_rad2_s2
    assert w == pytest.approx([PELICAN.pwm_to_omega_sq(p) for p in (1500, 1600, 1500, 1400)])
    assert s.u_cmd == pytest.approx(PELICAN.mixer().forward(w))
    assert s.armed is True and s.on_ground is None
    assert link.autopilot is not None and link.autopilot.system_id == 1
    assert [e.detail["state"] for e in out.events if e.kind == "link"] == ["connected"]


def test_hover_pwm_gives_weight(tmp_path: Path) -> None:
    ap = FakeAutopilot()
    recs = [(WALL0, ap.heartbeat())] + [(WALL0, b) for b in ap.frame(20)]
    _, out = replay(write_tlog(tmp_path / "h.tlog", recs))
    assert out.samples[0].u_cmd[0] == pytest.approx(PELICAN.weight_n)
    assert out.samples[0].u_cmd[1:] == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)


def test_actuator_output_status_preferred(tmp_path: Path) -> None:
    ap = FakeAutopilot()
    recs = [(WALL0, ap.heartbeat())]
    for t in (10, 20):
        recs += [(WALL0, ap.attitude(t)), (WALL0, ap.position(t)),
                 (WALL0, ap.actuators(t, [1700.0, 1700.0, 1700.0, 1700.0])),
                 (WALL0, ap.servo(t, (1100,) * 4))]
    _, out = replay(write_tlog(tmp_path / "aos.tlog", recs))
    assert len(out.samples) == 2
    for s in out.samples:
        assert s.omega_sq_cmd_rad2_s2 == pytest.approx([PELICAN.pwm_to_omega_sq(1700.0)] * 4)


def test_held_position_at_lower_rate(tmp_path: Path) -> None:
    """ArduPilot style: ATTITUDE at 100 Hz, position at 50 Hz, stamps differ per message."""
    ap = FakeAutopilot()
    recs = [(WALL0, ap.heartbeat())]
    for t in range(0, 200, 10):
        recs.append((WALL0, ap.attitude(t + 1)))
        recs.append((WALL0, ap.servo(t + 3)))
        if t % 20 == 0:
            recs.append((WALL0, ap.position(t + 2)))
    link, out = replay(write_tlog(tmp_path / "ap.tlog", recs))
    assert [s.t_boot_ms for s in out.samples] == list(range(1, 200, 10))
    assert link.stats.incomplete == 0


def test_duplicates_out_of_order_and_nan_dropped_and_counted(tmp_path: Path) -> None:
    ap = FakeAutopilot()
    recs = [(WALL0, ap.heartbeat())]
    recs += [(WALL0, b) for b in ap.frame(100)]
    recs += [(WALL0, b) for b in ap.frame(100)]  # duplicate frame: 3 duplicate parts
    recs += [(WALL0, b) for b in ap.frame(104)]
    recs += [(WALL0, ap.attitude(102))]  # out of order
    recs += [(WALL0, ap.attitude(108, rpy=(NAN, 0.0, 0.0)))]  # non-finite attitude
    recs += [(WALL0, ap.position(108, xyz=(0.0, math.inf, 0.0)))]  # non-finite position
    recs += [(WALL0, b) for b in ap.frame(112)]
    # without the reorder buffer: the drop rules themselves
    link, out = replay(write_tlog(tmp_path / "d.tlog", recs), LinkConfig(reorder_window_ms=0))
    assert [s.t_boot_ms for s in out.samples] == [100, 104, 112]
    assert link.stats.duplicate == 3
    assert link.stats.out_of_order == 1
    assert link.stats.non_finite == 2
    assert all(math.isfinite(v) for s in out.samples
               for group in (s.position_m, s.velocity_m_s, s.euler_rad, s.rates_rad_s,
                             s.omega_sq_cmd_rad2_s2, s.u_cmd)
               for v in group)


def test_gap_detected_on_autopilot_clock(tmp_path: Path) -> None:
    ap = FakeAutopilot()
    recs = flight(ap, 0, 400) + flight(ap, 600, 800)
    link, out = replay(write_tlog(tmp_path / "g.tlog", recs))
    gaps = [e for e in out.events if e.kind == "gap"]
    assert len(gaps) == 1 and link.stats.gaps == 1
    assert gaps[0].t_boot_ms == 600 and gaps[0].detail["gap_ms"] == 204
    assert gaps[0].detail["expected_ms"] == pytest.approx(4.0)


def test_link_lost_on_tlog_clock_and_reconnect(tmp_path: Path) -> None:
    """No HEARTBEAT for > 3 s of tlog time: lost, samples withheld; heartbeat again: reconnected."""
    ap = FakeAutopilot()
    recs = flight(ap, 0, 1004)  # heartbeat at t=0 only (period 1000 → t=0 and none at 1000? see below)
    # telemetry keeps coming for 5 s without heartbeats
    for t in range(1004, 6000, 4):
        recs.extend((WALL0 + t / 1000.0, b) for b in ap.frame(t))
    recs += flight(ap, 6000, 6100)  # heartbeat at 6000
    link, out = replay(write_tlog(tmp_path / "lost.tlog", recs))
    states = [(e.detail["state"], e.t_boot_ms) for e in out.events if e.kind == "link"]
    assert [s for s, _ in states] == ["connected", "lost", "reconnected"]
    lost_at = states[1][1]
    assert 4000 <= lost_at <= 4010  # last heartbeat at t=1000, lost just after 3 s
    assert link.stats.while_lost > 0
    assert all(not (4010 < s.t_boot_ms < 6000) for s in out.samples)
    assert link.stats.reconnects == 1 and link.state is LinkState.CONNECTED


def test_other_systems_ignored(tmp_path: Path) -> None:
    ap, other = FakeAutopilot(1, 1), FakeAutopilot(7, 1)
    recs = [(WALL0, ap.heartbeat())] + [(WALL0, b) for b in other.frame(50)]
    recs += [(WALL0, b) for b in ap.frame(60)]
    link, out = replay(write_tlog(tmp_path / "o.tlog", recs))
    assert [s.t_boot_ms for s in out.samples] == [60]
    assert link.stats.not_autopilot == 3


def test_udp_hot_telemetry_only_from_the_autopilot_found_in_the_same_datagram() -> None:
    # The datagram path hands the splitter's hot telemetry straight to the frame assembly: only
    # the autopilot's, and the autopilot a HEARTBEAT found counts for the rest of its datagram.
    from link_fakes import DatagramConnection

    ap, other = FakeAutopilot(1, 1), FakeAutopilot(7, 1)
    conn = DatagramConnection()
    conn.chunks = [b"".join(ap.frame(40)),  # before any HEARTBEAT: nobody's telemetry is used
                   b"".join([ap.heartbeat(), *ap.frame(50)]),
                   b"".join([*other.frame(60), *ap.frame(70)])]
    link = Link("fast", PELICAN, LinkConfig(dry_run=True), connection=conn)
    samples = []
    while conn.chunks:
        samples += link.poll(max_messages=100, timeout_s=0.0).samples
    assert [s.t_boot_ms for s in samples] == [50, 70]
    assert link.stats.not_autopilot == 6  # three parts of the frame at 40 ms, three of system 7's
    assert link.stats.messages_in == 13


def test_gcs_heartbeat_is_not_the_autopilot(tmp_path: Path) -> None:
    gcs = FakeAutopilot(255, 190)
    mav = gcs.mav
    hb = mavftc.MAVLink_heartbeat_message(mavftc.MAV_TYPE_GCS, mavftc.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
    recs = [(WALL0, hb.pack(mav))]
    link, _ = replay(write_tlog(tmp_path / "gcs.tlog", recs))
    assert link.autopilot is None and link.state is LinkState.WAITING


def test_reboot_restarts_the_timeline(tmp_path: Path) -> None:
    ap = FakeAutopilot()
    recs = flight(ap, 0, 10_000, period_ms=100)
    recs += [(WALL0 + 11.0 + t / 1000, b) for t in range(0, 300, 100) for b in ap.frame(t)]
    link, out = replay(write_tlog(tmp_path / "r.tlog", recs))
    assert link.stats.reboots == 1
    assert [s.t_boot_ms for s in out.samples[-3:]] == [0, 100, 200]
    assert any(e.kind == "reboot" for e in out.events)


def test_landed_state_reaches_samples(tmp_path: Path) -> None:
    ap = FakeAutopilot()
    recs = [(WALL0, ap.heartbeat()), (WALL0, ap.landed(mavftc.MAV_LANDED_STATE_ON_GROUND))]
    recs += [(WALL0, b) for b in ap.frame(10)]
    recs += [(WALL0, ap.landed(mavftc.MAV_LANDED_STATE_IN_AIR))]
    recs += [(WALL0, b) for b in ap.frame(20)]
    _, out = replay(write_tlog(tmp_path / "l.tlog", recs))
    assert [s.on_ground for s in out.samples] == [True, False]


def test_replay_never_sends(tmp_path: Path) -> None:
    ap = FakeAutopilot()
    link, _ = replay(write_tlog(tmp_path / "n.tlog", flight(ap, 0, 3000)))
    assert link.stats.messages_out == 0 and not link.can_send


def test_udp_fast_decoder_matches_pymavlink(tmp_path: Path) -> None:
    """The same bytes through the UDP fast path and through pymavlink's parser (tlog replay)."""
    import random

    from link_fakes import DatagramConnection

    rng = random.Random(4)
    ap = FakeAutopilot()
    datagrams = [ap.heartbeat()]
    packets = list(datagrams)  # a tlog holds one packet per record
    for k in range(50):
        t = 1000 + 10 * k
        rpy = tuple(rng.uniform(-1, 1) for _ in range(3))
        xyz = (rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(-20, 0))
        pwm = tuple(rng.uniform(1100, 1900) for _ in range(4))
        zero_rates = k % 5 == 0  # MAVLink 2 truncates trailing zero bytes: exercise the padding
        rates = (0.0, 0.0, 0.0) if zero_rates else tuple(rng.uniform(-2, 2) for _ in range(3))
        parts = [ap.attitude(t, rpy, rates), ap.position(t, xyz, (0.1, 0.0, 0.0)),
                 ap.actuators(t, pwm) if k >= 25 else ap.servo(t, pwm)]
        datagrams.append(b"".join(parts))
        packets += parts
    bad = bytearray(ap.attitude(2000))
    bad[-1] ^= 0xFF  # CRC broken: dropped and counted
    datagrams.append(bytes(bad))
    _, ref = replay(write_tlog(tmp_path / "ref.tlog", [(WALL0, d) for d in packets]))
    conn = DatagramConnection()
    conn.chunks = list(datagrams)
    link = Link("fast", PELICAN, LinkConfig(dry_run=True), connection=conn)
    fast = PollResult()
    while conn.chunks:
        fast.samples += link.poll(max_messages=10, timeout_s=0.0).samples
    assert len(fast.samples) == len(ref.samples) == 50
    for a, b in zip(fast.samples, ref.samples, strict=True):
        assert a == b
    assert link.stats.unknown == 1


def _ardupilot_rates_tlog(path: Path) -> Path:
    """ArduPilot as its adapter asks it: ATTITUDE and SERVO_OUTPUT_RAW at 100 Hz, position at
    50 Hz, EXTENDED_SYS_STATE at 2 Hz, for 6 s (the link checks the streams 2 + 2 s after connect)."""
    ap = FakeAutopilot()
    recs = []
    for t in range(0, 6000, 10):
        wall = WALL0 + t / 1000.0
        if t % 1000 == 0:
            recs.append((wall, ap.heartbeat(autopilot=mavftc.MAV_AUTOPILOT_ARDUPILOTMEGA)))
        recs.append((wall, ap.attitude(t + 1)))
        recs.append((wall, ap.servo(t + 3)))
        if t % 20 == 0:
            recs.append((wall, ap.position(t + 2)))
        if t % 500 == 0:
            recs.append((wall, ap.landed(mavftc.MAV_LANDED_STATE_IN_AIR)))
    return write_tlog(path, recs)


def _stream_statuses(link: Link, table: dict[int, float] | None) -> dict[str, tuple[str, float]]:
    out: dict[str, tuple[str, float]] = {}
    while not link.eof:
        if table is not None and link.autopilot is not None and not link.expected_rates_hz:
            link.request_stream_rates(table, link.now_s)  # what the adapter does on connect
        for ev in link.poll(max_messages=50).events:
            if ev.kind == "stream" and ev.detail["status"] != "requested":
                out[ev.detail["message"]] = (ev.detail["status"], ev.detail["expected_hz"])
    link.close()
    return out


def test_stream_check_judges_each_stream_at_the_rate_asked_for_it(tmp_path: Path) -> None:
    from companion.adapters.ardupilot import ARDUPILOT_STREAMS_HZ

    tlog = _ardupilot_rates_tlog(tmp_path / "ap.tlog")
    # A table that asks 50 Hz position: that is ok, not slow against the link's 100 Hz (the one
    # stream check is the link's; the adapter only hands it the table).
    table = {**ARDUPILOT_STREAMS_HZ, mavftc.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 50.0}
    got = _stream_statuses(Link(str(tlog), PELICAN), table)
    assert got == {"ATTITUDE": ("ok", 100.0), "LOCAL_POSITION_NED": ("ok", 50.0),
                   "SERVO_OUTPUT_RAW": ("ok", 100.0), "EXTENDED_SYS_STATE": ("ok", 2.0)}
    # Without a table (the project's SITL) every stream is judged at --stream-rate.
    got = _stream_statuses(Link(str(tlog), PELICAN), None)
    assert got == {"ATTITUDE": ("ok", 100.0), "LOCAL_POSITION_NED": ("slow", 100.0),
                   "SERVO_OUTPUT_RAW": ("ok", 100.0)}


def test_reorder_buffer_puts_late_parts_back_in_order(tmp_path: Path) -> None:
    """Parts arriving out of order within the window are re-ordered by stamp, not dropped (from
    the first out-of-order frame on, which opens the buffer and is itself dropped); one older
    than the window (and a duplicate) still is dropped and counted."""
    ap = FakeAutopilot()
    frames = {t: ap.frame(t) for t in range(100, 400, 10)}
    recs = [(WALL0, ap.heartbeat())]
    order = list(frames)
    # swap neighbours pairwise: every other frame arrives after its successor
    for i in range(0, len(order) - 1, 2):
        order[i], order[i + 1] = order[i + 1], order[i]
    for t in order:
        recs += [(WALL0, b) for b in frames[t]]
    recs += [(WALL0, ap.attitude(200))]  # far older than the window by now: dropped
    recs += [(WALL0, b) for b in ap.frame(400)]
    recs += [(WALL0, b) for b in ap.frame(400)]  # duplicate: 3 duplicate parts
    link, out = replay(write_tlog(tmp_path / "r.tlog", recs), LinkConfig(reorder_window_ms=40))
    assert [s.t_boot_ms for s in out.samples] == list(range(110, 410, 10))
    assert link.stats.out_of_order == 3 + 1 and link.stats.duplicate == 3
    assert link.stats.reordered >= len(order) // 2
    _, out0 = replay(tmp_path / "r.tlog", LinkConfig(reorder_window_ms=0))
    assert len(out0.samples) < len(out.samples)  # what the buffer saves
