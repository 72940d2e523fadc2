"""A short network fuzz (tools.fuzz, 10⁴ frames) against a real ``python -m sitl serve`` and a real
``python -m companion``: each stays alive with no traceback and keeps its heartbeat; the SITL
answers a valid command within 1 s afterwards. The SITL's pace under the storm is printed (the
≥ 95 % target is the endpoint's to meet; not asserted here yet)."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from companion.link import HEARTBEAT_PERIOD_S
from tests.integration.sitl_harness import REPO, sitl_cmd, stop_process
from tools.fuzz import FuzzConfig, FuzzReport, Target, run
from tools.pair import free_udp_port

pytestmark = pytest.mark.integration
ENV = dict(os.environ, PYTHONPATH=str(REPO))
FRAMES = 10_000
SEED = 12
SPEEDUP = 5.0
MAX_HEARTBEAT_GAP_S = 1.0
MAX_COMMAND_RTT_S = 1.0
START_TIMEOUT_S = 30.0


def _popen(cmd: list[str], log: Path) -> subprocess.Popen[Any]:
    with log.open("wb") as err:
        return subprocess.Popen(cmd, cwd=REPO, env=ENV, stdout=subprocess.DEVNULL, stderr=err)


def _fuzz(target: Target, proc: subprocess.Popen[Any], log: Path, what: str, cfg: FuzzConfig) -> FuzzReport:
    """Run the storm, stop the process whatever happens, print the report and check what every
    target must show: alive, no traceback, every frame sent, heartbeats during and after."""
    try:
        report = run(target, cfg, pid=proc.pid, stderr_log=log)
        alive = proc.poll() is None
    finally:
        target.close()
        stop_process(proc)
    print(f"\n-- fuzz {what} --\n{report.text(SPEEDUP if what == 'sitl' else None)}")
    assert alive and report.pid_alive, log.read_text()
    assert report.traceback is False, report.log_excerpt
    assert report.frames_sent == FRAMES and sum(report.frames_by_kind.values()) == FRAMES
    assert report.phases["during"].heartbeats > 0 and report.phases["after"].heartbeats > 0
    return report


def test_fuzz_storm_against_the_sitl(tmp_path: Path) -> None:
    target = Target(listen=("127.0.0.1", 0))
    log = tmp_path / "sitl.stderr.log"
    proc = _popen(sitl_cmd([f"udpout:127.0.0.1:{target.port}"], speedup=SPEEDUP), log)
    report = _fuzz(target, proc, log, "sitl", FuzzConfig(frames=FRAMES, seed=SEED, settle_s=1.5, after_s=2.0))
    assert report.max_heartbeat_gap_s <= MAX_HEARTBEAT_GAP_S
    rtt = report.command_rtt_s
    assert rtt is not None and rtt <= MAX_COMMAND_RTT_S, report.command_rtts_s
    assert report.phases["during"].pace is not None  # printed above; the target is the endpoint's work


def test_fuzz_storm_against_the_companion(tmp_path: Path) -> None:
    port = free_udp_port()
    log = tmp_path / "companion.stderr.log"
    events = tmp_path / "events.jsonl"
    proc = _popen([sys.executable, "-m", "companion", "--master", f"udpin:127.0.0.1:{port}", "--vehicle",
                   "pelican", "--events", str(events)], log)
    deadline = time.monotonic() + START_TIMEOUT_S
    while not (events.exists() and events.stat().st_size > 0):  # listening once it writes events
        if proc.poll() is not None or time.monotonic() > deadline:
            stop_process(proc)
            pytest.fail(f"companion did not start: {log.read_text()}")
        time.sleep(0.05)
    # the companion answers no commands and has no sim clock: heartbeats are its liveness. The
    # fuzzer plays its autopilot (1, 1), so the storm's frames from those ids reach its telemetry path.
    cfg = FuzzConfig(frames=FRAMES, seed=SEED, settle_s=2.5, after_s=2.5, clock_hz=0, command=False,
                     autopilot_ids=(1, 1))
    report = _fuzz(Target(connect=("127.0.0.1", port)), proc, log, "companion", cfg)
    # its heartbeat is 1 Hz on its own clock, so a gap is that period at best: no heartbeat may
    # come more than MAX_HEARTBEAT_GAP_S late
    assert report.max_heartbeat_gap_s <= HEARTBEAT_PERIOD_S + MAX_HEARTBEAT_GAP_S
    assert '"state":"connected","system_id":1,"component_id":1' in events.read_text()
