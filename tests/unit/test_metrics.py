"""tools.metrics on synthetic series whose answers are known in closed form."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from tools import metrics as M
from tools.pair import md_cell
from tools.pair_inputs import PairConfig, Strategy, derive_bounds, derive_scenario, with_values


def test_common_samples_matches_on_stamps_not_order() -> None:
    t, a, b = M.common_samples([30, 10, 20], [3.0, 1.0, 2.0], [20, 40, 10], [20.0, 40.0, 10.0])
    assert t.tolist() == [10, 20]
    assert a.tolist() == [1.0, 2.0] and b.tolist() == [10.0, 20.0]


def test_rmse_and_amplitude_ratio_of_a_scaled_sine() -> None:
    t = np.arange(0.0, 50.0, 0.01)
    truth = 2.0 * np.sin(2 * math.pi * 0.2 * t)
    est = 0.9 * truth
    assert M.rmse(est, truth) == pytest.approx(0.1 * 2.0 / math.sqrt(2.0), rel=1e-3)
    assert M.amplitude_ratio(est, truth) == pytest.approx(0.9, rel=1e-6)


@pytest.mark.parametrize("lag_s", [0.0, 0.137, 0.2, -0.05])
def test_lag_from_cross_correlation_resolves_below_one_sample(lag_s: float) -> None:
    t = np.arange(0.0, 40.0, 0.01)
    truth = 2.0 * np.sin(2 * math.pi * 0.2 * t)
    est = 2.0 * np.sin(2 * math.pi * 0.2 * (t - lag_s))  # est trails truth by lag_s
    assert M.lag_xcorr_s(t, est, truth, max_lag_s=1.0) == pytest.approx(lag_s, abs=2e-3)


def test_score_estimate_uses_only_the_window() -> None:
    t = np.arange(0.0, 10.0, 0.01)
    truth = np.where(t >= 5.0, 1.0 * np.sin(2 * math.pi * t), 0.0)
    est = truth + np.where(t < 5.0, 100.0, 0.0)  # garbage outside the window
    s = M.score_estimate(t, est, truth, 5.0, 10.0)
    assert s.rmse == pytest.approx(0.0, abs=1e-12)
    assert s.amplitude_ratio == pytest.approx(1.0)
    assert s.n_samples == 500


def test_empty_window_is_a_typed_error() -> None:
    with pytest.raises(M.MetricsError):
        M.score_estimate([0.0, 1.0, 2.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], 5.0, 6.0)
    with pytest.raises(ValueError):  # MetricsError is a ValueError
        M.rmse([1.0], [1.0, 2.0])


def test_detection_delay_and_false_alarms() -> None:
    d = M.detection_delay([10.0, 75.45, 80.0], onset_s=75.0)
    assert d.first_s == 75.45 and d.delay_s == pytest.approx(0.45) and d.false_before_onset == 1
    assert M.detection_delay([], 75.0).delay_s is None


def test_isolation_names_rotors_in_order_and_peaks() -> None:
    events = [{"type": "isolation", "t_boot_ms": 70_000, "rotor": 3, "magnitude": 5.0},
              {"type": "isolation", "t_boot_ms": 76_000, "rotor": 2, "magnitude": 1900.0},
              {"type": "isolation", "t_boot_ms": 90_000, "rotor": 2, "magnitude": 2001.0}]
    est = np.array([[1.0, -2000.0, 3.0, 0.5], [0.0, 1500.0, -4.0, 0.0]])
    s = M.isolation(events, est, after_s=75.0)
    assert s.rotors == (2,) and s.correct(2) and s.first_s == 76.0 and s.magnitude == 2001.0
    assert s.peak_abs == (1.0, 2000.0, 4.0, 0.5)


def test_tracking_error_rms_and_peak() -> None:
    t = np.arange(0.0, 4.0, 1.0)
    ref = np.zeros((4, 3))
    pos = np.array([[0.0, 0, 0], [3.0, 4.0, 0], [0.0, 0, 1.0], [0.0, 0, 100.0]])
    s = M.tracking_error(t, pos, ref, 0.0, 3.0)  # the last sample is outside
    assert s.peak_m == 5.0 and s.peak_at_s == 1.0
    assert s.rms_m == pytest.approx(math.sqrt((0 + 25 + 1) / 3))


def test_touchdown_speed_is_taken_before_the_ground_zeroes_it() -> None:
    t = np.arange(0.0, 30.0, 0.01)
    z = np.clip(10.0 - 0.5 * np.clip(t - 5.0, 0.0, None), 0.0, None)
    vz = np.where((t > 5.0) & (z > 0.0), -0.5, 0.0)
    td = M.touchdown(t, z, vz)
    assert td is not None and td.t_s == pytest.approx(25.0, abs=0.03) and td.speed_m_s == pytest.approx(0.5)
    assert M.touchdown(t, np.zeros_like(t), vz) is None  # never airborne
    assert M.mean_descent_speed_m_s(t, vz, 7.0, 24.0) == pytest.approx(0.5)


def test_parking_timeline_from_events_and_truth() -> None:
    t = np.arange(0.0, 60.0, 0.01)
    fault = np.where((t >= 10.0) & (t < 15.0), 12.0 * np.sin(2 * math.pi * 0.1 * (t - 10.0)), 0.0)
    z = np.where(t < 20.0, 10.0, np.clip(10.0 - 0.5 * (t - 20.0), 0.0, None))
    vz = np.where((t >= 20.0) & (z > 0.0), -0.5, 0.0)
    ev = [{"type": "detection", "t_boot_ms": 5_000, "channel": "thrust"},
          {"type": "detection", "t_boot_ms": 10_300, "channel": "thrust"},
          {"type": "severity", "t_boot_ms": 11_000, "level": "AFTA", "channel": "thrust"},
          {"type": "severity", "t_boot_ms": 12_000, "level": "PARKING", "channel": "thrust"},
          {"type": "parking", "t_boot_ms": 12_000, "phase": "HOLD"},
          {"type": "parking", "t_boot_ms": 20_000, "phase": "LAND"},
          {"type": "parking", "t_boot_ms": 40_100, "phase": "DISARM"}]
    p = M.parking_timeline(ev, t, z, vz, fault, bound_n=9.81, crashed=np.zeros_like(t))
    assert p.fault_onset_s == pytest.approx(10.01) and p.detected_s == 10.3
    assert p.bound_exceeded_s == pytest.approx(10.0 + math.asin(9.81 / 12.0) / (2 * math.pi * 0.1), abs=0.011)
    assert (p.parking_s, p.hover_s, p.land_s, p.disarm_s) == (12.0, 12.0, 20.0, 40.1)
    assert p.touchdown is not None and p.touchdown.speed_m_s == pytest.approx(0.5)
    assert p.landing_speed_m_s == pytest.approx(0.5) and not p.crashed
    assert [s.value for s in M.severity_timeline(ev)] == ["AFTA", "PARKING"]


def test_results_do_not_depend_on_the_record_rate() -> None:
    # the same flight seen at 100 Hz and at 50 Hz (what a different --speedup must not change)
    t = np.arange(0.0, 30.0, 0.01)
    truth = np.sin(2 * math.pi * 0.2 * t)
    est = np.sin(2 * math.pi * 0.2 * (t - 0.2))
    a = M.score_estimate(t, est, truth, 2.0, 30.0)
    b = M.score_estimate(t[::2], est[::2], truth[::2], 2.0, 30.0)
    assert a.lag_s == pytest.approx(b.lag_s, abs=2e-3) and a.rmse == pytest.approx(b.rmse, rel=1e-2)


def test_with_values_sets_keys_in_their_tables_and_leaves_the_source_alone() -> None:
    data = {"name": "x", "controller": "normal", "observer": {"omega_b": 10.0}, "other": {"omega_b": 1.0}}
    out = with_values(data, {("observer", "omega_b"): 3.0, ("controller",): "pftc", ("new", "k"): 1})
    assert out["observer"] == {"omega_b": 3.0} and out["other"] == {"omega_b": 1.0}
    assert out["controller"] == "pftc" and out["new"] == {"k": 1}
    assert data["observer"] == {"omega_b": 10.0} and "new" not in data


def test_derived_scenario_and_bounds_parse_back_with_the_strategy_applied(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """The copies a strategy flies are whole TOML files the loaders accept, with only its keys changed."""
    import tomllib

    from companion.bounds import BOUNDS_DIR, load_bounds
    from companion.model.vehicle import load_profile
    from sitl.scenario import load_scenario, resolve_path

    pftc = derive_scenario(PairConfig("rectangle_fatal", tmp_path, strategy=Strategy.PFTC))
    assert pftc.parent == tmp_path and load_scenario(pftc).controller == "pftc"
    src = tomllib.loads(resolve_path("rectangle_fatal").read_text())
    got = tomllib.loads(pftc.read_text())
    assert {k: v for k, v in got.items() if k != "controller"} == \
        {k: v for k, v in src.items() if k != "controller"}
    assert derive_scenario(PairConfig("rectangle_fatal", tmp_path)) == resolve_path("rectangle_fatal")

    bounds = derive_bounds(PairConfig("rectangle_fatal", tmp_path, strategy=Strategy.AFTC))
    assert bounds is not None
    thrust = tomllib.loads(bounds.read_text())["severity"]["thrust_n"]
    shipped = tomllib.loads((BOUNDS_DIR / "pelican.toml").read_text())["severity"]["thrust_n"]
    assert thrust == dict(shipped, na=0.1, pfta=0.1)  # the parking (AFTA) bound is the file's
    load_bounds(bounds, load_profile("pelican"))  # the companion accepts it
    assert derive_bounds(PairConfig("rectangle_fatal", tmp_path)) is None


def test_md_cell_escapes_pipes() -> None:
    assert md_cell("max |f̂|") == "max \\|f̂\\|"


def test_parking_bound_follows_the_flown_airframe(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """read_pair takes the vehicle from pair.json; the parking bound is that airframe's
    min(m g, T_max − m g), not the pelican's 9.81 N."""
    import json

    from companion.model.vehicle import load_profile
    from tools.pair import read_pair

    for name in ("pelican", "ardupilot_quad"):
        (tmp_path / "pair.json").write_text(json.dumps({"vehicle": name}))
        data = read_pair(tmp_path)
        assert data.vehicle == name
        assert data.parking_bound_n == pytest.approx(load_profile(name).max_tolerable_thrust_fault_n)
    assert load_profile("ardupilot_quad").max_tolerable_thrust_fault_n != pytest.approx(9.81)


def test_pair_refuses_a_ground_start_scenario_before_starting_anything(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """`sitl serve` waits on the ground to be armed; the pair runner sends no commands, so it
    says so up front instead of flying nothing until its timeout."""
    from tools.pair import PairConfig, PairConfigError, run_pair

    with pytest.raises(PairConfigError, match="takeoff_land.*starts on the ground"):
        run_pair(PairConfig("takeoff_land", tmp_path / "run"))
    assert not (tmp_path / "run" / "sitl.stdout.log").exists()
    assert not list((tmp_path / "run").glob("*.stdout.log"))


def test_tlog_reader_frames_with_the_project_framer_and_skips_what_does_not_frame(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """Wanted messages come back in order with who sent them; garbage between records is skipped
    to the next record that checks, and a record cut at the end is dropped."""
    from companion.mavlink.dialect import mavftc
    from tools.pair_records import AUTOPILOT_COMPID, iter_tlog

    autopilot = mavftc.MAVLink(None, srcSystem=1, srcComponent=AUTOPILOT_COMPID)
    companion = mavftc.MAVLink(None, srcSystem=1, srcComponent=mavftc.MAV_COMP_ID_ONBOARD_COMPUTER)

    def record(t_us: int, mav: Any, msg: Any) -> bytes:
        return t_us.to_bytes(8, "big") + bytes(msg.pack(mav))

    hb = mavftc.MAVLink_heartbeat_message(mavftc.MAV_TYPE_QUADROTOR, mavftc.MAV_AUTOPILOT_GENERIC,
                                          mavftc.MAV_MODE_FLAG_SAFETY_ARMED, 0, 0, 3)
    att = mavftc.MAVLink_attitude_message(10, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0)  # not wanted
    comp = mavftc.MAVLink_ftc_compensation_message(20, 1, 1, mavftc.MAVFTC_STRATEGY_AFTC,
                                                   [1.0, 0.0, 0.0, 0.0], 0, [1.0] * 8)
    buf = (record(1, autopilot, hb) + record(2, autopilot, att) + b"\xfd\x09garbage!"
           + record(3, companion, comp) + record(4, autopilot, hb))
    path = tmp_path / "run.tlog"
    path.write_bytes(buf + record(5, autopilot, hb)[:-3])
    got = [(m.get_type(), from_autopilot) for m, from_autopilot in
           iter_tlog(path, ("HEARTBEAT", "FTC_COMPENSATION"))]
    assert got == [("HEARTBEAT", True), ("FTC_COMPENSATION", False), ("HEARTBEAT", True)]
