"""End to end: ``python -m sitl serve`` and ``python -m companion`` as two processes over UDP.

Issue 4's acceptance list. The SITL runs at --speedup 10 (results do not depend on it: both
sides run on the SITL's clock), with --truth so that the companion's tlog holds FTC_SIM_TRUTH to
score against (the companion itself never uses it). Each test starts and stops its own two
processes (companion_pair.run_pair stops both, even on failure).
"""

from __future__ import annotations

from pathlib import Path

import pytest
from companion_pair import REPO, PairRun, best_lag_s, estimate_vs_truth, rmse, run_pair

from companion.mavlink.dialect import mavftc

pytestmark = [pytest.mark.slow, pytest.mark.integration]

SPEEDUP = 10.0
ONSET_S = 75.0  # the paper scenarios' fault onset


def first_detection_s(run: PairRun, after_s: float, channel: str = "thrust") -> float:
    ts = [e["t_boot_ms"] / 1000.0 for e in run.of_type("detection")
          if e["channel"] == channel and e["t_boot_ms"] / 1000.0 >= after_s]
    assert ts, f"no {channel} detection after {after_s} s: {run.of_type('detection')}"
    return ts[0]


def assert_clean_link(run: PairRun, frames: int) -> None:
    """Nothing the companion itself could cause; on a starved machine a stalled SITL or companion
    can lose a few datagrams (the link reports them as gaps), so up to 5 % may be missing."""
    stop = run.events[-1]
    assert stop["type"] == "stop", run.companion_log
    d = stop["dropped"]
    assert d["duplicate"] == d["out_of_order"] == d["non_finite"] == 0, stop
    assert stop["samples"] >= 0.95 * frames, (stop, run.sitl_log)
    if stop["gaps"]:
        print(f"note: {stop['gaps']} gaps; {frames - stop['samples']} of {frames} samples missing")
    assert run.sitl_rc == 0, run.sitl_log


#: The shipped noisy-flight bounds: thrust ωb = 3 rad/s, the issue's design point with the paper's noise.
NOISY_BOUNDS = REPO / "companion" / "bounds" / "pelican_noisy.toml"


def test_scenario1_slow_sine_rmse_and_detection(tmp_path: Path) -> None:
    run = run_pair(tmp_path, "scenario1_f2", speedup=SPEEDUP, duration_s=150.0)
    assert_clean_link(run, 15_000)
    series = estimate_vs_truth(run, "f_hat_thrust", 0, ONSET_S + 2.0, 150.0)
    assert len(series) > 5000
    r, det = rmse([(e, t) for _, e, t in series]), first_detection_s(run, ONSET_S - 1.0) - ONSET_S
    print(f"scenario1 1/50 Hz: RMSE {r:.4f} N, detection {det:.2f} s")
    assert r <= 0.05
    assert det <= 1.3


def test_scenario1_fast_sine_rmse_lag_and_detection(tmp_path: Path) -> None:
    run = run_pair(tmp_path, "scenario1_f1", speedup=SPEEDUP, duration_s=150.0)
    assert_clean_link(run, 15_000)
    series = estimate_vs_truth(run, "f_hat_thrust", 0, ONSET_S + 2.0, 150.0)
    r, det = rmse([(e, t) for _, e, t in series]), first_detection_s(run, ONSET_S - 1.0) - ONSET_S
    lag_s, _ = best_lag_s(series, max_lag_s=1.0)
    print(f"scenario1 1/5 Hz: RMSE {r:.4f} N, lag {lag_s:.3f} s, detection {det:.2f} s")
    assert r <= 0.4
    assert lag_s <= 0.25
    assert det <= 0.6


def test_scenario2_rotor2_isolated(tmp_path: Path) -> None:
    run = run_pair(tmp_path, "scenario2_rotor2", speedup=SPEEDUP, duration_s=150.0)
    assert_clean_link(run, 15_000)
    isolations = [e for e in run.of_type("isolation") if e["t_boot_ms"] >= ONSET_S * 1000]
    assert isolations and {e["rotor"] for e in isolations} == {2}
    amplitudes = []
    for i in range(4):
        s = estimate_vs_truth(run, f"f_hat_rotor{i + 1}_omega_sq", i, ONSET_S + 5.0, 150.0, rotor=True)
        amplitudes.append(max(abs(e) for _, e, _ in s))
    print(f"scenario2: rotor ω² offset amplitudes {[round(a, 2) for a in amplitudes]}")
    assert amplitudes[1] == pytest.approx(2000.0, rel=0.05)
    for i in (0, 2, 3):
        assert amplitudes[i] < 0.01 * 2000.0, amplitudes


def test_altitude_noise_rmse(tmp_path: Path) -> None:
    run = run_pair(tmp_path, "noise_altitude_sensor", speedup=SPEEDUP, duration_s=150.0,
                   companion_args=("--bounds", str(NOISY_BOUNDS)))
    assert_clean_link(run, 15_000)
    series = estimate_vs_truth(run, "f_hat_thrust", 0, ONSET_S + 2.0, 150.0)
    r = rmse([(e, t) for _, e, t in series])
    print(f"altitude noise, ωb = 3: RMSE {r:.4f} N")
    assert r <= 0.2


def test_fault_free_noisy_flight_has_no_detection(tmp_path: Path) -> None:
    src = (REPO / "sitl" / "scenarios" / "noise_altitude_sensor.toml").read_text()
    scenario = tmp_path / "noise_fault_free.toml"
    scenario.write_text(src[: src.index("[[faults]]")].replace("duration_s = 150.0", "duration_s = 300.0")
                        .replace('name = "noise_altitude_sensor"', 'name = "noise_fault_free"'))
    run = run_pair(tmp_path / "run", str(scenario), speedup=SPEEDUP, duration_s=300.0,
                   companion_args=("--bounds", str(NOISY_BOUNDS)))
    assert_clean_link(run, 30_000)
    print(f"fault-free noisy 300 s: {run.events[-1]['samples']} samples, "
          f"{len(run.of_type('detection'))} detections")
    assert run.of_type("detection") == []
    assert {e["level"] for e in run.of_type("severity")} <= {"NA"}


def test_fatal_fault_parks_and_lands_softly(tmp_path: Path) -> None:
    run = run_pair(tmp_path, "rectangle_fatal", speedup=SPEEDUP, duration_s=180.0)
    assert_clean_link(run, 18_000)
    levels = [e["level"] for e in run.of_type("severity")]
    assert levels and levels[-1] == "PARKING"
    phases = [e["phase"] for e in run.of_type("parking")]
    assert phases[:4] == ["HOLD", "LAND", "DISARM", "DONE"], phases
    acks = {e["name"]: e["result"] for e in run.of_type("ack")}
    assert acks.get("MAV_CMD_NAV_LAND") == "ACCEPTED"
    assert acks.get("MAV_CMD_COMPONENT_ARM_DISARM") == "ACCEPTED"
    # compensation stayed on while parking: FTC_COMPENSATION streamed
    assert run.received.get("FTC_COMPENSATION", 0) > 100
    # touchdown speed from the simulator's truth, at the first sample on the ground
    ts = sorted(run.truth)
    touch = next(i for i, t in enumerate(ts) if i and run.truth[t].position_ned[2] > -0.01)
    vz = run.truth[ts[touch - 1]].velocity_ned[2]
    print(f"fatal fault: levels {levels}, phases {phases}, touchdown {vz:.3f} m/s")
    assert 0.0 < vz <= 0.6
    assert not any(run.truth[t].crashed for t in ts)
    assert not [e for e in run.of_type("statustext") if e["text"].startswith("Crash")]
    hb = run.last_from_autopilot["HEARTBEAT"]
    assert not hb.base_mode & mavftc.MAV_MODE_FLAG_SAFETY_ARMED  # motors off
    assert max(run.last_from_autopilot["ACTUATOR_OUTPUT_STATUS"].actuator[:4]) <= 1000.0
