"""tools.pair end to end: the SITL and the companion as two processes over loopback UDP.

The fatal-fault scenario must end in a soft, disarmed landing with a report; a process that
crashes, is killed or hangs must fail the run naming that process, with both processes stopped
and the records kept. Ports are ephemeral (tools.pair binds port 0 to find one).
"""

from __future__ import annotations

import os
import signal
import threading
from pathlib import Path

import pytest

from tools.pair import PairConfig, PairTimeout, read_pair, run_pair, summarize, write_pair_report

pytestmark = [pytest.mark.slow, pytest.mark.integration]


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


def test_fatal_fault_parks_lands_softly_and_reports(tmp_path: Path) -> None:
    # ×5, not ×20: on a loaded machine the companion's wall-clock lag is speedup × as much flight
    # time, and the fatal climb-and-hold is marginal enough for that to decide a crash
    # (docs/reliability.md, "Degraded link")
    run = run_pair(PairConfig("rectangle_fatal", tmp_path, speedup=5.0, duration_s=175.0))
    report = write_pair_report(run)
    assert run.ok, run.error
    assert run.sitl_rc == 0 and run.companion_rc == 0
    s = summarize(read_pair(tmp_path), run.scenario_path)
    assert s.severity and s.severity[-1].value == "PARKING"
    p = s.parking
    assert p is not None and p.hover_s is not None and p.land_s is not None and p.disarm_s is not None
    assert p.touchdown is not None and 0.0 < p.touchdown.speed_m_s <= 0.6
    assert s.armed_at_end is False and max(s.last_pwm_us) <= 1000.0  # motors off
    assert not s.crashed
    text = report.read_text()
    assert "PARKING" in text and "touchdown" in text and (tmp_path / "fig_estimates.png").exists()


def test_companion_that_cannot_start_is_named(tmp_path: Path) -> None:
    run = run_pair(PairConfig("scenario1_f2", tmp_path, vehicle="no_such_profile", duration_s=5.0))
    report = write_pair_report(run)
    assert run.error is not None and run.error.process == "companion"
    assert "start-up" in run.error.reason and "code 2" in run.error.reason
    assert any("no_such_profile" in line for line in run.error.log_tail), run.error.log_tail
    assert "FAILED" in report.read_text()


def test_killed_sitl_fails_the_run_and_keeps_the_records(tmp_path: Path) -> None:
    pids: dict[str, int] = {}

    def kill_sitl_soon(started: dict[str, int]) -> None:
        pids.update(started)
        threading.Timer(4.0, os.kill, (started["sitl"], signal.SIGKILL)).start()

    run = run_pair(PairConfig("scenario1_f2", tmp_path, speedup=5.0, duration_s=150.0),
                   on_started=kill_sitl_soon)
    assert run.error is not None and run.error.process == "sitl", run.error
    assert "code -9" in run.error.reason
    assert _gone(pids["sitl"]) and _gone(pids["companion"])
    data = read_pair(tmp_path)
    assert len(data.truth_t_ms) > 100 and len(data.trace["t_boot_ms"]) > 100  # what was recorded stays
    assert "FAILED" in write_pair_report(run).read_text()


def test_hung_sitl_is_detected_and_stopped(tmp_path: Path) -> None:
    pids: dict[str, int] = {}

    def freeze_sitl_soon(started: dict[str, int]) -> None:
        pids.update(started)
        threading.Timer(4.0, os.kill, (started["sitl"], signal.SIGSTOP)).start()

    run = run_pair(PairConfig("scenario1_f2", tmp_path, speedup=5.0, duration_s=150.0, stall_s=6.0),
                   on_started=freeze_sitl_soon)
    assert isinstance(run.error, PairTimeout), run.error
    assert run.error.process == "sitl" and "link lost" in run.error.reason
    assert _gone(pids["sitl"]) and _gone(pids["companion"])
