"""The monitor sees a SITL + companion pair over zenoh, and scores the estimate against the truth.

One run (module fixture) of four processes on loopback: ``tools.router`` (port 0), the SITL
(``python -m sitl serve ... --zenoh-connect``, publishing ``sim/v1/truth``), the companion
(``python -m companion ... --zenoh-connect``, publishing ``mavftc/v1/*``) and ``tools.monitor``
recording everything. Both vehicle processes use their default name ``v1`` (from sysid 1), so
the monitor folds truth and estimates into one row. The MAVLink port is ephemeral; every
process is stopped by the fixture even when a step fails. The scenario is written here: a
constant 4.5 N thrust offset from 5 s of sim time (PFTA for the pelican's 3/6/10 N bounds).
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from tools.pair import free_udp_port

pytestmark = [pytest.mark.slow, pytest.mark.integration]

ROOT = Path(__file__).resolve().parents[2]
FAULT_START_S = 5.0
FAULT_N = 4.5
SIM_DURATION_S = 25.0
SPEEDUP = 10.0

SCENARIO = f"""
name = "zenoh_pair_thrust_step"
description = "hover at 10 m; constant {FAULT_N} N thrust offset from {FAULT_START_S} s"
duration_s = {SIM_DURATION_S}
seed = 3
controller = "normal"

[vehicle]
profile = "pelican"

[rates]
physics_hz = 1000
control_hz = 500
output_hz = 100

[initial]
pos_m = [0.0, 0.0, 10.0]

[trajectory]
kind = "hover"
pos_m = [0.0, 0.0, 10.0]

[[faults]]
target = "thrust"
kind = "offset"
waveform = "constant"
amplitude = {FAULT_N}
start_s = {FAULT_START_S}
"""


class Proc:
    """A child process with stdout/stderr in files (no pipes to fill up)."""

    def __init__(self, name: str, args: list[str], out: Path) -> None:
        self.name = name
        self.stdout_path = out / f"{name}.stdout"
        self.stderr_path = out / f"{name}.stderr"
        with open(self.stdout_path, "w") as so, open(self.stderr_path, "w") as se:
            self.popen = subprocess.Popen([sys.executable, *args], cwd=ROOT, stdout=so, stderr=se, text=True)

    def stdout(self) -> str:
        return self.stdout_path.read_text()

    def stderr(self) -> str:
        return self.stderr_path.read_text()

    def wait_for(self, what: str, ready: Any, timeout_s: float = 20.0) -> None:
        t_end = time.monotonic() + timeout_s
        while not ready():
            if self.popen.poll() is not None:
                raise AssertionError(f"{self.name} exited ({self.popen.returncode}) before {what}:\n"
                                     f"{self.stderr()[-2000:]}")
            if time.monotonic() > t_end:
                raise AssertionError(f"{self.name}: no {what} within {timeout_s} s:\n{self.stderr()[-2000:]}")
            time.sleep(0.05)

    def stop(self, sig: int = signal.SIGTERM, timeout_s: float = 10.0) -> int:
        if self.popen.poll() is None:
            self.popen.send_signal(sig)
            try:
                self.popen.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait()
        return int(self.popen.returncode)


@dataclass
class PairRun:
    records: list[dict[str, Any]]
    summary: dict[str, str]
    sitl_out: str
    monitor_rc: int
    sitl_rc: int


@pytest.fixture(scope="module")
def pair_run(tmp_path_factory: pytest.TempPathFactory) -> Iterator[PairRun]:
    out = tmp_path_factory.mktemp("zenoh_pair")
    scenario = out / "scenario.toml"
    scenario.write_text(SCENARIO)
    record = out / "telemetry.jsonl"
    events = out / "events.jsonl"
    port = free_udp_port()
    procs: list[Proc] = []
    try:
        router = Proc("router", ["-m", "tools.router", "--listen", "tcp/127.0.0.1:0"], out)
        procs.append(router)
        router.wait_for("listening line", lambda: router.stdout().startswith("listening "))
        endpoint = router.stdout().split()[1]
        monitor = Proc("monitor", ["-m", "tools.monitor", "--connect", endpoint, "--record", str(record),
                                   "--duration", "120"], out)
        procs.append(monitor)
        monitor.wait_for("readiness line", lambda: "monitoring " in monitor.stderr())
        companion = Proc("companion", ["-m", "companion", "--master", f"udpin:127.0.0.1:{port}",
                                       "--vehicle", "pelican", "--events", str(events),
                                       "--zenoh-connect", endpoint], out)
        procs.append(companion)
        # its first event says it listens on the MAVLink port (as tools.pair waits)
        companion.wait_for("start event", lambda: events.exists() and events.stat().st_size > 0)
        sitl = Proc("sitl", ["-m", "sitl", "serve", "--scenario", str(scenario),
                             "--out", f"udpout:127.0.0.1:{port}", "--speedup", f"{SPEEDUP:g}",
                             "--duration", f"{SIM_DURATION_S:g}", "--zenoh-connect", endpoint], out)
        procs.append(sitl)
        sitl_rc = sitl.popen.wait(timeout=SIM_DURATION_S / SPEEDUP * 6 + 30)
        time.sleep(1.0)  # the last samples reach the monitor
        monitor_rc = monitor.stop(signal.SIGINT)  # prints one summary line per vehicle at exit
        text = monitor.stdout()
        lines = [ln for ln in text.splitlines() if ln.startswith("vehicle=v1 ")]
        assert len(lines) == 1, text
        summary = dict(kv.split("=", 1) for kv in lines[0].split())
        records = [json.loads(x) for x in record.read_text().splitlines()]
        yield PairRun(records, summary, sitl.stdout() + sitl.stderr(), monitor_rc, sitl_rc)
    finally:
        for p in reversed(procs):  # every process this fixture started, even after a failure
            p.stop()


def _samples(run: PairRun, key: str) -> list[dict[str, Any]]:
    return [r["payload"] for r in run.records if r.get("key") == key and "payload" in r]


def test_monitor_sees_the_sitl_and_companion_pair(pair_run: PairRun) -> None:
    run = pair_run
    assert run.sitl_rc == 0, run.sitl_out
    assert run.monitor_rc == 0
    assert "zenoh truth on sim/v1/truth" in run.sitl_out
    estimates = _samples(run, "mavftc/v1/estimate")
    severities = _samples(run, "mavftc/v1/severity")
    truths = _samples(run, "sim/v1/truth")
    n_sim = SIM_DURATION_S * 1000 / 20  # both published at 50 Hz of sim time by default
    assert len(truths) >= 0.9 * n_sim and len(estimates) >= 0.8 * n_sim, (len(truths), len(estimates))
    assert all(t["t_boot_ms"] % 20 == 0 for t in truths)  # on the sim-time grid
    levels = [s["level"] for s in severities]
    assert "PFTA" in levels, levels
    first = next(s for s in severities if s["level"] == "PFTA")
    assert FAULT_START_S * 1000 < first["t_boot_ms"] < (FAULT_START_S + 3.0) * 1000, first
    assert run.summary["severity"] == levels[-1] == "PFTA", run.summary
    assert run.summary["max_f_hat_index"] == "0"  # thrust
    assert float(run.summary["truth_max_u_fault"]) == pytest.approx(FAULT_N, rel=1e-6)
    assert int(run.summary["truth"]) == len(truths) and int(run.summary["estimates"]) == len(estimates)


def test_truth_and_estimate_agree_on_the_fault_over_zenoh(pair_run: PairRun) -> None:
    # Both stamps are sim time (the companion runs on the autopilot's time_boot_ms), on the
    # same 20 ms grid, so samples pair up exactly by t_boot_ms.
    truth = {t["t_boot_ms"]: t for t in _samples(pair_run, "sim/v1/truth")}
    est = {e["t_boot_ms"]: e for e in _samples(pair_run, "mavftc/v1/estimate")}
    common = sorted(set(truth) & set(est))
    assert len(common) > 0.7 * len(est), (len(common), len(est))
    settled = [t for t in common if t >= (FAULT_START_S + 3.0) * 1000]
    before = [t for t in common if t < FAULT_START_S * 1000 - 500]
    assert len(settled) > 300 and len(before) > 100
    err = sorted(abs(est[t]["f_hat"][0] - truth[t]["u_fault"][0]) for t in settled)
    median, p95 = err[len(err) // 2], err[int(0.95 * len(err))]
    assert all(truth[t]["u_fault"][0] == pytest.approx(FAULT_N) for t in settled)
    assert median < 0.1 * FAULT_N and p95 < 0.2 * FAULT_N, (median, p95)
    quiet = max(abs(est[t]["f_hat"][0]) for t in before)
    assert quiet < 0.2 * FAULT_N, quiet  # no fault, no estimate
    print(f"zenoh scoring: {len(settled)} settled samples, |f_hat - u_fault| median {median:.3f} N, "
          f"p95 {p95:.3f} N; fault-free max |f_hat| {quiet:.3f} N")
