"""The fleet's parts that need no process: each pair's arguments, what counts as a drop, the N search."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import pytest

from tools.bench_fleet import search
from tools.fleet import FleetConfig, pair_config, vehicle_result
from tools.pair import PairRun

ROUTER = "tcp/127.0.0.1:7999"


def _arg(args: tuple[str, ...], flag: str) -> str:
    return args[args.index(flag) + 1]


def test_pairs_get_distinct_sysids_names_and_directories(tmp_path: Path) -> None:
    cfg = FleetConfig(n=3, out=tmp_path)
    pcs = [pair_config(cfg, k, ROUTER) for k in (1, 2, 3)]
    assert [_arg(p.sitl_args, "--sysid") for p in pcs] == ["1", "2", "3"]
    assert [_arg(p.companion_args, "--sysid") for p in pcs] == ["1", "2", "3"]
    assert [_arg(p.sitl_args, "--name") for p in pcs] == ["v1", "v2", "v3"]
    assert [_arg(p.companion_args, "--name") for p in pcs] == ["v1", "v2", "v3"]
    assert all(_arg(p.sitl_args, "--zenoh-connect") == ROUTER == _arg(p.companion_args, "--zenoh-connect")
               for p in pcs)
    assert len({p.out for p in pcs}) == 3 and all(p.out.parent == tmp_path for p in pcs)


def _heartbeat_tlog(path: Path, stamps_s: dict[int, list[float]]) -> None:
    """A tlog of HEARTBEATs of system 1: by component, at these wall times."""
    from companion.mavlink.dialect import mavftc

    records = []
    for compid, stamps in stamps_s.items():
        mav = mavftc.MAVLink(None, srcSystem=1, srcComponent=compid)
        for t in stamps:
            beat = mav.heartbeat_encode(mavftc.MAV_TYPE_QUADROTOR, mavftc.MAV_AUTOPILOT_GENERIC, 0, 0, 0)
            records.append((t, beat.pack(mav)))
    path.write_bytes(b"".join(struct.pack(">Q", round(t * 1e6)) + p for t, p in sorted(records)))


def test_late_parts_are_not_drops_gaps_are(tmp_path: Path) -> None:
    pc = pair_config(FleetConfig(n=1, out=tmp_path, duration_s=10.0), 1, ROUTER)
    pc.out.mkdir()
    on_time = [1000.0 + k * 1.02 for k in range(10)]
    _heartbeat_tlog(pc.out / "companion.tlog", {1: on_time, 191: [t + 0.3 for t in on_time]})
    stop = {"type": "stop", "samples": 1000, "gaps": 0,
            "dropped": {"duplicate": 0, "out_of_order": 0, "late": 1, "non_finite": 0, "incomplete": 0,
                        "while_lost": 0}}
    (pc.out / "events.jsonl").write_text(json.dumps(stop) + "\n")
    (pc.out / "sitl_stats.json").write_text(json.dumps({"deadline_misses": 3, "realtime_factor": 0.999}))
    run = PairRun(pc, tmp_path / "s.toml", 10.0)
    v = vehicle_result("v1", run, None, {})
    assert v.dropped_total == 0 and v.holds_real_time and v.heartbeats_late == 0
    assert v.heartbeat_gap_s["autopilot"] == pytest.approx(1.02) == v.heartbeat_gap_s["companion"]
    # one autopilot heartbeat 0.2 s late (a gap of 1.22 s) is one late, and the vehicle does not hold
    late = [*on_time[:5], *(t + 0.2 for t in on_time[5:])]
    _heartbeat_tlog(pc.out / "companion.tlog", {1: late, 191: [t + 0.3 for t in on_time]})
    v = vehicle_result("v1", run, None, {})
    assert v.heartbeats_late == 1 and v.heartbeat_gap_s["autopilot"] == pytest.approx(1.22)
    assert not v.holds_real_time
    # without the companion's tlog nothing says the heartbeats were on time
    (pc.out / "companion.tlog").unlink()
    v = vehicle_result("v1", run, None, {})
    assert v.heartbeats_late is None and not v.holds_real_time
    _heartbeat_tlog(pc.out / "companion.tlog", {1: on_time, 191: on_time})
    stop["gaps"] = 1
    (pc.out / "events.jsonl").write_text(json.dumps(stop) + "\n")
    v = vehicle_result("v1", run, None, {})
    assert v.dropped_total == 1 and not v.holds_real_time


def _fly_up_to(limit: int, calls: list[int]):  # type: ignore[no-untyped-def]
    def fly(n: int) -> dict[str, object]:
        calls.append(n)
        return {"n": n, "holds": n <= limit}
    return fly


def test_search_doubles_then_bisects() -> None:
    calls: list[int] = []
    best, rows = search(2, 24, _fly_up_to(15, calls), quiet=True)
    assert best == 15 and calls == [2, 4, 8, 16, 12, 14, 15]
    assert [r["n"] for r in rows] == sorted(calls)
    calls.clear()
    assert search(2, 8, _fly_up_to(15, calls), quiet=True)[0] == 8 and calls == [2, 4, 8]
    calls.clear()
    assert search(4, 24, _fly_up_to(2, calls), quiet=True)[0] == 2 and calls == [4, 2, 3]
    calls.clear()
    assert search(1, 24, _fly_up_to(0, calls), quiet=True)[0] == 0 and calls == [1]
