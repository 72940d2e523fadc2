"""A fleet of two pairs on one router, with the monitor: records, summary, and every process stopped.

The pairs fly paced (speedup 2) for a few sim seconds: enough for the companions to receive
telemetry, the SITLs to publish truth and the monitor to see both vehicles.
"""

from __future__ import annotations

import json
import os
import threading
import time
from pathlib import Path

import pytest

from tools.fleet import Fleet, FleetConfig, proc_cpu_s

pytestmark = [pytest.mark.slow, pytest.mark.integration]

FLEET = 2
FLIGHT_S = 6.0
SPEEDUP = 2.0
#: the SITLs fly for several seconds: the stop request must end the fleet well before
STOP_AFTER_S = 1.0


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie is gone for our purpose (its parent reaped it, or will)
    return proc_cpu_s(pid) is not None and "Z" not in Path(f"/proc/{pid}/stat").read_text().split(")")[1][:3]


def test_two_pairs_and_the_monitor(tmp_path: Path) -> None:
    cfg = FleetConfig(n=FLEET, out=tmp_path, duration_s=FLIGHT_S, speedup=SPEEDUP, monitor=True,
                      monitor_log=True)
    fleet = Fleet(cfg)
    res = fleet.run()
    assert res.ok, [v.error for v in res.vehicles]
    names = [v.name for v in res.vehicles]
    assert names == ["v1", "v2"]
    for v in res.vehicles:
        d = tmp_path / v.name
        for f in ("events.jsonl", "trace.csv", "companion.tlog", "pair.json", "sitl_stats.json"):
            assert (d / f).stat().st_size > 0, f
        assert v.samples is not None and v.samples > 0
        assert v.deadline_misses is not None and v.realtime_factor is not None
        assert set(v.cpu) == {"sitl", "companion"}
        assert all(c.cpu_s is not None and c.cpu_s > 0 for c in v.cpu.values())
    # both processes of every pair ended cleanly (the SITL at its --duration, the companion stopped)
    pairs = [json.loads((tmp_path / n / "pair.json").read_text()) for n in names]
    assert all(p["sitl_rc"] == 0 and p["companion_rc"] == 0 for p in pairs)
    summary = json.loads((tmp_path / "fleet.json").read_text())
    assert [v["name"] for v in summary["vehicles"]] == names
    assert "| v1 |" in (tmp_path / "summary.md").read_text()
    # the monitor saw both vehicles' estimates and both SITLs' truth on the one router
    keys = {json.loads(line)["key"] for line in (tmp_path / "monitor.jsonl").read_text().splitlines()}
    for n in names:
        assert f"mavftc/{n}/estimate" in keys and f"sim/{n}/truth" in keys
    pids = [c.pid for d in fleet.cpu.values() for c in d.values()]
    assert fleet.monitor is not None and fleet.monitor.poll() is not None
    assert not any(_alive(p) for p in pids)


def test_stop_ends_every_process(tmp_path: Path) -> None:
    fleet = Fleet(FleetConfig(n=FLEET, out=tmp_path, duration_s=120.0, speedup=1.0))
    started = threading.Event()

    def stop_when_flying() -> None:
        while len(fleet.cpu) < FLEET:
            time.sleep(0.1)
        started.set()
        time.sleep(STOP_AFTER_S)
        fleet.stop()

    th = threading.Thread(target=stop_when_flying)
    th.start()
    t0 = time.monotonic()
    res = fleet.run()
    th.join()
    assert started.is_set()
    assert time.monotonic() - t0 < 60.0
    pids = [c.pid for d in fleet.cpu.values() for c in d.values()]
    assert len(pids) == 2 * FLEET
    assert not any(_alive(p) for p in pids)
    for v in res.vehicles:  # stopped early: fewer samples than the flight holds, records closed
        assert v.samples is not None and v.samples < v.expected_samples


def test_cli_bad_n(tmp_path: Path) -> None:
    from tools.fleet import main

    with pytest.raises(SystemExit) as e:
        main(["0", "--out", str(tmp_path)])
    assert e.value.code == 2
