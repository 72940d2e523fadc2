"""What the whole companion takes from a real autopilot, on the recorded ArduPilot tlog in tests/data.

- The motor model: PARAM_VALUEs (here from a tlog) → ParamCollector → the autopilot's motor model applied to
  the link's PWM map (``Link.set_pwm_map``), with a ``motor_model`` event saying where each field
  came from; a crafted tlog whose MOT_THST_EXPO differs from the profile changes the samples.
- Thrust-scale calibration (``--calibrate-thrust``): a profile whose thrust per command is 15 % low
  gives a phantom detection without it, none with it, and the calibration reports 1/0.85.

Replays run in process and stop once the hover is well established (t_boot ≈ 70 s) to stay quick.
``ardupilot-sitl/nofault.tlog`` is the shared fault-free ArduPilot SITL flight trimmed by
``tools/trim_tlog.py`` (tests/data/README.md): its set-up (the PARAM_VALUEs read here, ~3.6 s),
then 40–76 s of the flight: lift-off at 43 s, hover from 52 s; the landing is not kept.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import pytest

from companion.app import AppConfig, Companion
from companion.mavlink.dialect import mavftc
from companion.mavlink.framer import STX_V2, TLOG_STAMP_LEN, iter_tlog
from companion.model.vehicle import VehicleProfile, load_profile
from companion.samples import Sample

REPO = Path(__file__).resolve().parents[2]
DATA = REPO / "tests" / "data"
NOFAULT = DATA / "ardupilot-sitl" / "nofault.tlog"

PROFILE_TOML = REPO / "companion" / "model" / "profiles" / "ardupilot_quad.toml"


def replay(tlog: Path, profile: VehicleProfile, tmp_path: Path, *, until_ms: int | None = 70_000,
           **cfg: Any) -> tuple[list[dict[str, Any]], list[Sample]]:
    events = tmp_path / f"ev{len(list(tmp_path.iterdir()))}.jsonl"
    app = Companion(AppConfig(master=str(tlog), vehicle=profile.name, events=events, **cfg), profile)
    samples: list[Sample] = []
    process = app.process

    def keep(s: Sample) -> None:
        samples.append(s)
        process(s)

    app.process = keep  # type: ignore[method-assign]
    app.run(should_stop=lambda: until_ms is not None and app.link.t_boot_ms > until_ms)
    return [json.loads(line) for line in events.read_text().splitlines()], samples


def rewrite_param(src: Path, dst: Path, name: str, value: float) -> int:
    """Copy a tlog with every PARAM_VALUE of ``name`` re-encoded with ``value`` (same header)."""
    data, out, n, start = src.read_bytes(), bytearray(), 0, 0
    mav = mavftc.MAVLink(None)
    for r in iter_tlog(data):
        p = r.packet
        rec = data[start:p.end]
        start = p.end
        if p.msg_id == mavftc.MAVLINK_MSG_ID_PARAM_VALUE and data[p.start] == STX_V2:
            msg = mav.decode(bytearray(data[p.start:p.end]))
            if msg.param_id == name:
                new = mavftc.MAVLink_param_value_message(name.encode(), value, msg.param_type,
                                                         msg.param_count, msg.param_index)
                mav.seq, mav.srcSystem, mav.srcComponent = data[p.start + 4], p.sysid, p.compid
                rec = rec[:TLOG_STAMP_LEN] + new.pack(mav)
                n += 1
        out += rec
    dst.write_bytes(bytes(out))
    return n


def hover_thrust_n(samples: list[Sample], t0_ms: int = 60_000, t1_ms: int = 70_000) -> float:
    u = [s.u_cmd[0] for s in samples if t0_ms <= s.t_boot_ms <= t1_ms]
    assert len(u) > 500
    return sum(u) / len(u)


def of_type(events: list[dict[str, Any]], kind: str) -> list[dict[str, Any]]:
    return [e for e in events if e["type"] == kind]


def test_tlog_params_give_the_motor_model(tmp_path: Path) -> None:
    events, samples = replay(NOFAULT, load_profile("ardupilot_quad"), tmp_path, until_ms=50_000)
    (mm,) = of_type(events, "motor_model")
    assert mm["autopilot"] == "ardupilot" and mm["missing"] == []
    assert set(mm["sources"].values()) == {"param"}  # every field from the vehicle's parameters
    assert mm["frame"] == "class 1, plus"
    assert mm["thrust_expo"] == pytest.approx(0.65) and mm["spin_min"] == pytest.approx(0.15)
    assert not any(k.startswith("SIM_") for k in mm["params"])  # simulator truth never read
    assert mm["t_boot_ms"] <= samples[0].t_boot_ms  # in place before the first sample


def test_crafted_thrust_expo_overrides_the_profile(tmp_path: Path) -> None:
    crafted = tmp_path / "expo050.tlog"
    assert rewrite_param(NOFAULT, crafted, "MOT_THST_EXPO", 0.5) >= 1
    prof = load_profile("ardupilot_quad")
    base_ev, base = replay(NOFAULT, prof, tmp_path)
    ev, got = replay(crafted, prof, tmp_path)
    (mm,) = of_type(ev, "motor_model")
    assert mm["thrust_expo"] == pytest.approx(0.5) and mm["sources"]["thrust_expo"] == "param"
    assert prof.pwm.thrust_expo == pytest.approx(0.65)  # the profile said otherwise
    # Same PWMs, other model: the hover thrust follows the vehicle's expo, not the profile's.
    pwm_us = prof.omega_sq_to_pwm([s for s in base if s.t_boot_ms >= 60_000][0].omega_sq_cmd_rad2_s2[0])
    want = (dataclasses.replace(prof.pwm, thrust_expo=0.5).pwm_to_thrust_fraction(pwm_us)
            / prof.pwm.pwm_to_thrust_fraction(pwm_us))
    assert hover_thrust_n(got) / hover_thrust_n(base) == pytest.approx(want, rel=0.01)
    assert want > 1.05


def low_thrust_profile(tmp_path: Path, factor: float) -> VehicleProfile:
    """The shipped profile with T_max (thrust per command) × factor: the "thrust coefficient" that
    matters. (b alone cancels: the profile derives ω²_max from m g / (N b).)"""
    text = PROFILE_TOML.read_text()
    old = "omega_sq_max_frac_hover = 2.5643"
    assert old in text
    path = tmp_path / "ardupilot_quad_low.toml"
    path.write_text(text.replace(old, f"omega_sq_max_frac_hover = {2.5643 * factor!r}"))
    return load_profile(str(path))


def test_calibration_removes_a_phantom_thrust_fault(tmp_path: Path) -> None:
    prof = low_thrust_profile(tmp_path, 0.85)
    plain, _ = replay(NOFAULT, prof, tmp_path, until_ms=60_000)
    assert of_type(plain, "detection"), "a 15 % thrust model error should read as a fault"
    cal_ev, samples = replay(NOFAULT, prof, tmp_path, until_ms=None, calibrate_thrust=True)
    assert of_type(cal_ev, "detection") == []
    assert {e["level"] for e in of_type(cal_ev, "severity")} <= {"NA"}
    (applied,) = [e for e in of_type(cal_ev, "calibration") if e["state"] == "applied"]
    assert applied["scale"] == pytest.approx(1 / 0.85, rel=0.02)
    assert applied["segment_s"] >= 3.0 and 0.0 < applied["residual_std"] < 0.05
    # applied to the commanded thrust the observers see: the hover's U_T is the weight again
    # (calibration accepted at ~58 s; the hover after it, to the end of the recorded window)
    assert applied["t_boot_ms"] < 65_000
    assert hover_thrust_n(samples, 65_000, 75_000) == pytest.approx(prof.weight_n, rel=0.01)


def test_calibration_gives_way_to_violent_motion(tmp_path: Path) -> None:
    """Observers are frozen while calibrating; a flip-like motion ends that at once."""
    prof = load_profile("ardupilot_quad")
    app = Companion(AppConfig(master=str(NOFAULT), vehicle=prof.name, calibrate_thrust=True), prof)
    app._start_calibration()
    s = Sample(1000, (0.0, 0.0, 5.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
               (1e5,) * 4, (prof.weight_n, 0.0, 0.0, 0.0), on_ground=False, armed=True)
    assert app._calibrating(s)
    flip = Sample(1010, s.position_m, s.velocity_m_s, (0.7, 0.0, 0.0), (2.0, 0.0, 0.0),
                  s.omega_sq_cmd_rad2_s2, s.u_cmd, on_ground=False, armed=True)
    assert not app._calibrating(flip) and app._calibrator is None and app.thrust_calibration is None
    app.close()

