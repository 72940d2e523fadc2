"""Replay of the real ArduPilot / PX4 SITL tlogs in tests/data through the link alone.

The tlogs are the shared recordings trimmed by ``tools/trim_tlog.py`` (tests/data/README.md): the
recording's set-up (heartbeats, parameters, stream requests, frames before any position), then one
window of flight on the autopilot's unchanged clock. ``ardupilot-sitl/nofault.tlog`` keeps 40–76 s:
the EKF origin (position from 41.6 s), lift-off at 43 s, hover from 52.152 s (the flight's
``takeoff_reached``); its landing is not kept. ``px4-sih/px4_nofault.tlog`` keeps 10 s of hover.
Between the set-up and the window the link is lost and reconnected, which starts the frame
assembly and the stream check afresh.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from companion.link import Link, PollResult
from companion.model.vehicle import load_profile

REPO = Path(__file__).resolve().parents[2]
DATA = REPO / "tests" / "data"


def replay_all(path: Path, profile: str) -> tuple[Link, PollResult]:
    link = Link(str(path), load_profile(profile))
    out = PollResult()
    while not link.eof:
        r = link.poll(max_messages=2000)
        out.samples += r.samples
        out.events += r.events
    link.close()
    return link, out


def kept_until_ms(folder: str, case: str) -> int:
    """End of the trimmed file's flight window (its manifest's last window)."""
    manifest = json.loads((DATA / folder / "manifest.json").read_text())
    entry = next(f for f in manifest["files"] if f["case"] == case)
    end_ms: int = entry["kept"]["windows_time_boot_ms"][-1][1]
    return end_ms


def test_ardupilot_nofault_samples_at_the_attitude_rate() -> None:
    link, out = replay_all(DATA / "ardupilot-sitl" / "nofault.tlog", "ardupilot_quad")
    assert link.autopilot is not None and link.autopilot.autopilot == 3  # ARDUPILOTMEGA
    # In flight (takeoff_reached 52152 .. the window's end): ATTITUDE 100 Hz, position 50 Hz held.
    flight = [s for s in out.samples if 52_152 <= s.t_boot_ms < kept_until_ms("ardupilot-sitl", "nofault")]
    span_s = (flight[-1].t_boot_ms - flight[0].t_boot_ms) / 1000.0
    assert len(flight) / span_s == pytest.approx(100.0, rel=0.01)
    assert link.stats.gaps == 0
    assert link.stats.duplicate == link.stats.out_of_order == link.stats.non_finite == 0
    # before the EKF has an origin there is no LOCAL_POSITION_NED: those frames are incomplete
    assert link.stats.incomplete > 0
    rates = link.stream_rates_hz()
    assert rates["ATTITUDE"] == pytest.approx(100.0, rel=0.01)
    assert rates["SERVO_OUTPUT_RAW"] == pytest.approx(100.0, rel=0.01)
    # hover: z-up ~10 m, commanded thrust ≈ weight within the profile's thrust-model accuracy
    hover = [s for s in flight if 60_000 <= s.t_boot_ms < 70_000]
    mean_z = sum(s.position_m[2] for s in hover) / len(hover)
    assert 9.0 < mean_z < 11.0
    p = load_profile("ardupilot_quad")
    mean_ut = sum(s.u_cmd[0] for s in hover) / len(hover)
    assert mean_ut == pytest.approx(p.weight_n, rel=0.05)


def test_px4_uses_actuator_output_status_when_present() -> None:
    link, out = replay_all(DATA / "px4-sih" / "px4_nofault.tlog", "px4_sih_quadx")
    assert link.autopilot is not None and link.autopilot.autopilot == 12  # PX4
    assert "ACTUATOR_OUTPUT_STATUS" in link.stream_rates_hz()
    assert len(out.samples) > 1000
    ts = [s.t_boot_ms for s in out.samples]
    assert ts == sorted(set(ts))  # strictly increasing: the autopilot's clock, no repeats
