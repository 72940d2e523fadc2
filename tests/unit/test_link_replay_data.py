"""Replay of the real ArduPilot / PX4 SITL tlogs in ../shared/data (see its README).

The data lives outside the repository: ``Path(repo_root).parent / 'shared' / 'data'`` (the same
relative place locally and in CI). Skipped, saying so, only if it is truly absent.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from companion.link import Link, PollResult
from companion.model.vehicle import load_profile

REPO = Path(__file__).resolve().parents[2]
DATA = REPO.parent / "shared" / "data"

needs_data = pytest.mark.skipif(not (DATA / "README.md").exists(),
                                reason=f"shared data not found at {DATA} (expected ../shared/data)")


def replay_all(path: Path, profile: str) -> tuple[Link, PollResult]:
    link = Link(str(path), load_profile(profile))
    out = PollResult()
    while not link.eof:
        r = link.poll(max_messages=2000)
        out.samples += r.samples
        out.events += r.events
    link.close()
    return link, out


@needs_data
def test_ardupilot_nofault_samples_at_the_attitude_rate() -> None:
    link, out = replay_all(DATA / "ardupilot-sitl" / "nofault.tlog", "ardupilot_quad")
    assert link.autopilot is not None and link.autopilot.autopilot == 3  # ARDUPILOTMEGA
    # In flight (takeoff_reached 52152 .. land_mode 102164): ATTITUDE 100 Hz, position 50 Hz held.
    flight = [s for s in out.samples if 52_152 <= s.t_boot_ms < 102_164]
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


@needs_data
def test_px4_uses_actuator_output_status_when_present() -> None:
    link, out = replay_all(DATA / "px4-sih" / "px4_nofault.tlog", "px4_sih_quadx")
    assert link.autopilot is not None and link.autopilot.autopilot == 12  # PX4
    assert "ACTUATOR_OUTPUT_STATUS" in link.stream_rates_hz()
    assert len(out.samples) > 1000
    ts = [s.t_boot_ms for s in out.samples]
    assert ts == sorted(set(ts))  # strictly increasing: the autopilot's clock, no repeats
