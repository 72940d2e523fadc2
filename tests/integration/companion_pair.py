"""Run the SITL and the companion as two processes over loopback UDP, and score the result.

Not a test module: helpers for tests/integration/test_companion_*.py. Every process started
here is stopped here (tools.pair's ChildProcess: SIGTERM, then kill), whatever happens in the caller.
Child logs: ``<out>/{companion,sitl}.{stdout,stderr}.log``.
"""

from __future__ import annotations

import csv
import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

# What the pair runner shares with tools.pair (the lead's pair runner): the repository root, the
# free-port helper, the child-process wrapper (own session; SIGTERM, then kill; logs in files)
# and the tlog scan.
from tools.pair import REPO, ChildProcess, free_udp_port, iter_tlog

__all__ = ["REPO", "PairRun", "free_udp_port", "load_run", "read_tlog", "run_pair"]


@dataclass
class PairRun:
    out: Path
    companion_rc: int | None = None
    sitl_rc: int | None = None
    events: list[dict[str, Any]] = field(default_factory=list)
    trace: list[dict[str, float]] = field(default_factory=list)
    truth: dict[int, Any] = field(default_factory=dict)  # t_boot_ms -> FTC_SIM_TRUTH
    received: dict[str, int] = field(default_factory=dict)
    last_from_autopilot: dict[str, Any] = field(default_factory=dict)  # message type -> newest
    sitl_log: str = ""
    companion_log: str = ""

    def of_type(self, kind: str) -> list[dict[str, Any]]:
        return [e for e in self.events if e["type"] == kind]


def run_pair(out: Path, scenario: str, *, speedup: float = 10.0, duration_s: float | None = None,
             vehicle: str = "pelican", companion_args: tuple[str, ...] = (), timeout_s: float = 240.0,
             sitl_args: tuple[str, ...] = ()) -> PairRun:
    out.mkdir(parents=True, exist_ok=True)
    port = free_udp_port()
    comp_cmd = [sys.executable, "-m", "companion", "--master", f"udpin:127.0.0.1:{port}",
                "--vehicle", vehicle,
                "--events", str(out / "events.jsonl"), "--trace", str(out / "trace.csv"),
                "--tlog", str(out / "companion.tlog"), *companion_args]
    sitl_cmd = [sys.executable, "-m", "sitl", "serve", "--scenario", scenario, "--out",
                f"udpout:127.0.0.1:{port}", "--speedup", str(speedup), "--truth", *sitl_args]
    if duration_s is not None:
        sitl_cmd += ["--duration", str(duration_s)]
    run = PairRun(out)
    comp = ChildProcess("companion", comp_cmd, out)
    sitl: ChildProcess | None = None
    try:
        # the companion must be listening before the SITL's first frame
        deadline = time.monotonic() + 20.0
        while not (out / "events.jsonl").exists() or (out / "events.jsonl").stat().st_size == 0:
            if comp.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"companion did not start: {_log(out, 'companion')}")
            time.sleep(0.05)
        sitl = ChildProcess("sitl", sitl_cmd, out)
        run.sitl_rc = sitl.popen.wait(timeout=timeout_s)
        time.sleep(0.5)  # let the companion drain its socket
    finally:
        if sitl is not None:
            sitl.stop()
        run.companion_rc = comp.stop()
    return load_run(out, run)


def load_run(out: Path, run: PairRun | None = None) -> PairRun:
    """Read a pair run's files (also for a run directory left by an earlier test)."""
    run = run or PairRun(out)
    run.sitl_log = _log(out, "sitl")
    run.companion_log = _log(out, "companion")
    run.events = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines() if line]
    with open(out / "trace.csv", newline="") as fh:
        run.trace = [{k: (float(v) if k not in ("severity", "strategy", "parking_phase") else v)  # type: ignore[misc]
                      for k, v in row.items()} for row in csv.DictReader(fh)]
    for m, from_autopilot in iter_tlog(out / "companion.tlog", PAIR_TLOG_TYPES):
        t = m.get_type()
        run.received[t] = run.received.get(t, 0) + 1
        if from_autopilot:
            run.last_from_autopilot[t] = m
        if t == "FTC_SIM_TRUTH":
            run.truth[int(m.time_boot_ms)] = m
    return run


def _log(out: Path, name: str) -> str:
    files = (out / f"{name}.stdout.log", out / f"{name}.stderr.log")
    return "".join(p.read_text(errors="replace") for p in files if p.exists())


#: The companion tlog's messages the e2e tests read.
PAIR_TLOG_TYPES = ("FTC_SIM_TRUTH", "ACTUATOR_OUTPUT_STATUS", "FTC_COMPENSATION", "HEARTBEAT")


def read_tlog(path: Path, last: dict[str, Any] | None = None) -> tuple[dict[int, Any], dict[str, int]]:
    """Every message of a tlog through pymavlink's own tlog reader (the CLI test checks that it can)."""
    from companion.mavlink.connection import open_connection
    from companion.mavlink.dialect import mavftc

    conn = open_connection(str(path), source_system=0, source_component=0)  # a reader: never sends
    truth: dict[int, Any] = {}
    counts: dict[str, int] = {}
    try:
        while True:
            m = conn.recv_msg()
            if m is None:
                break
            t = m.get_type()
            counts[t] = counts.get(t, 0) + 1
            if last is not None and m.get_srcComponent() == mavftc.MAV_COMP_ID_AUTOPILOT1:
                last[t] = m
            if t == "FTC_SIM_TRUTH":
                truth[int(m.time_boot_ms)] = m
    finally:
        conn.close()
    return truth, counts


def rmse(pairs: list[tuple[float, float]]) -> float:
    return math.sqrt(sum((a - b) ** 2 for a, b in pairs) / len(pairs))


def estimate_vs_truth(run: PairRun, column: str, truth_index: int, t0_s: float, t1_s: float,
                      rotor: bool = False) -> list[tuple[float, float, float]]:
    """(t_s, estimate, truth) where both exist, t0 ≤ t < t1."""
    out = []
    for row in run.trace:
        t_ms = int(row["t_boot_ms"])
        tr = run.truth.get(t_ms)
        if tr is None or not (t0_s <= t_ms / 1000.0 < t1_s):
            continue
        truth = tr.rotor_omega_sq_offset[truth_index] if rotor else tr.u_fault[truth_index]
        out.append((t_ms / 1000.0, row[column], float(truth)))
    return out


def best_lag_s(series: list[tuple[float, float, float]], max_lag_s: float = 1.0) -> tuple[float, float]:
    """The delay of the estimate behind the truth that minimises the RMSE: (lag_s, rmse)."""
    ts = [s[0] for s in series]
    est = [s[1] for s in series]
    tru = [s[2] for s in series]
    dt = (ts[-1] - ts[0]) / (len(ts) - 1)
    best = (0.0, rmse(list(zip(est, tru, strict=True))))
    for k in range(1, int(max_lag_s / dt) + 1):
        r = rmse(list(zip(est[k:], tru[:-k], strict=True)))
        if r < best[1]:
            best = (k * dt, r)
    return best
