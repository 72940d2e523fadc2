"""Issue 12 §5 across processes: a companion or a SITL killed (SIGKILL) in flight.

Real ``python -m sitl serve`` and ``python -m companion`` processes on ephemeral loopback ports.
The SITL also sends to a passive recorder — a second companion with ``--dry-run --adapter none``,
which sends nothing (so the SITL never takes it for a companion) and writes the vehicle's truth,
heartbeats and STATUSTEXTs into its own tlog and events — so that what the vehicle did after the
flying companion died is on record. Every process a test starts is stopped by it.

Checked: (1) the companion killed while it compensates (``rectangle_serious`` after
"Compensation: AFTC", and a constant partial loss of thrust): the SITL's companion-loss failsafe
says so in a STATUSTEXT and lands (touchdown ≤ 0.6 m/s, disarmed, no crash); the killed
companion's events, trace and tlog parse to within 0.5 s of wall time of the kill. (2) A companion
restarted while the SITL still holds its compensation takes it up from FTC_COMPENSATION_STATE: no
new detection, compensation kept, no failsafe, no crash. (3) The SITL killed: the companion
reports the link lost within 2 s of wall time and its files are complete.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import tomli_w

from companion.adapters.sitl import STATE_WAIT_MS
from companion.mavlink import framer
from companion.mavlink.dialect import mavftc
from tools.metrics import touchdown
from tools.pair_processes import ChildProcess, free_udp_port, wait_companion_started
from tools.pair_records import read_pair, read_trace

pytestmark = [pytest.mark.slow, pytest.mark.integration]

#: the targets
TOUCHDOWN_SPEED_MAX_M_S = 0.6
FILES_WITHIN_S = 0.5  # wall seconds between the kill and the last record of each file
LINK_LOST_WITHIN_S = 2.0  # wall seconds
#: how long a test waits for an event it depends on [wall s]
EVENT_TIMEOUT_S = 90.0
POLL_S = 0.02
#: the constant partial loss of thrust [N] from LOSS_START_S: beyond PFTC's 6 N, inside AFTC's cap
#: of 9.81 N on the pelican, so the companion compensates (a loss of effectiveness of the thrust
#: channel would scale the compensation down with it: not compensable by an offset)
LOSS_N = -7.0
LOSS_START_S = 20.0
#: the restart test starts the loss earlier: it flies at half real time
RESTART_LOSS_START_S = 8.0
RESTART_AFTER_LOSS_S = 12.0
#: the first companion is killed once its compensation has been in force this long [sim s]
#: (its FTC_COMPENSATION offsets have followed the estimate, not just the strategy switch)
COMPENSATING_FOR_S = 2.0
HOVER_M = 10.0
US_PER_S = 1e6
MS_PER_S = 1000.0


def _events(path: Path) -> list[dict[str, Any]]:
    """Every complete line of an events file (a SIGKILL may leave a last partial line)."""
    if not path.exists():
        return []
    lines = path.read_text().splitlines()
    out = []
    for i, line in enumerate(lines):
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            assert i == len(lines) - 1, f"{path}: line {i + 1} of {len(lines)} does not parse"
    return out


def _wait_for(what: str, pred: Callable[[], Any], timeout_s: float = EVENT_TIMEOUT_S) -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        got = pred()
        if got:
            return got
        time.sleep(POLL_S)
    raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")


def _statustexts(events: list[dict[str, Any]], source: str = "autopilot") -> list[tuple[int, str]]:
    return [(int(e["t_boot_ms"]), str(e.get("text", ""))) for e in events
            if e.get("type") == "statustext" and e.get("source") == source]


def _has_text(path: Path, prefix: str) -> Callable[[], Any]:
    return lambda: next((t for t in _statustexts(_events(path)) if t[1].startswith(prefix)), None)


def _tlog_last_wall_s(path: Path) -> float:
    """The wall time (unix s) of the last complete record of a tlog."""
    last = None
    for rec in framer.iter_tlog(path.read_bytes(), 0):
        last = rec
    assert last is not None, f"{path}: no complete record"
    return last.t_usec / US_PER_S


class Pair:
    """A SITL, the companion(s) it flies with, and a passive recorder; :meth:`stop` ends all."""

    def __init__(self, out: Path, scenario: Path | str, speedup: float, duration_s: float,
                 signing_key: Path | None = None) -> None:
        self.out = out
        self.scenario = scenario
        self.speedup = speedup
        self.duration_s = duration_s
        self.signing = [] if signing_key is None else ["--signing-key", str(signing_key)]
        self.port = free_udp_port()
        self.monitor_port = free_udp_port()
        self.procs: list[ChildProcess] = []

    def files(self, name: str) -> dict[str, Path]:
        """A companion's files, in its own directory under the names :func:`read_pair` reads."""
        return {"events": self.out / name / "events.jsonl", "trace": self.out / name / "trace.csv",
                "tlog": self.out / name / "companion.tlog"}

    def start_companion(self, name: str, port: int | None = None, *extra: str) -> ChildProcess:
        f = self.files(name)
        cmd = [sys.executable, "-m", "companion", "--master", f"udpin:127.0.0.1:{port or self.port}",
               "--vehicle", "pelican", "--events", str(f["events"]), "--trace", str(f["trace"]),
               "--tlog", str(f["tlog"]), *self.signing, *extra]
        (self.out / name).mkdir(parents=True, exist_ok=True)
        proc = ChildProcess(name, cmd, self.out / name)
        self.procs.append(proc)
        wait_companion_started(proc, f["events"])
        return proc

    def start_monitor(self) -> ChildProcess:
        return self.start_companion("monitor", self.monitor_port, "--dry-run", "--adapter", "none")

    def start_sitl(self) -> ChildProcess:
        cmd = [sys.executable, "-m", "sitl", "serve", "--scenario", str(self.scenario),
               "--vehicle", "pelican", "--out", f"udpout:127.0.0.1:{self.port}",
               "--out", f"udpout:127.0.0.1:{self.monitor_port}", "--speedup", f"{self.speedup:g}",
               "--truth", "--duration", f"{self.duration_s:g}", *self.signing]
        proc = ChildProcess("sitl", cmd, self.out)
        self.procs.append(proc)
        return proc

    def stop(self) -> None:
        for p in reversed(self.procs):
            p.stop()


@pytest.fixture
def pairs() -> Iterator[list[Pair]]:
    made: list[Pair] = []
    yield made
    for p in made:
        p.stop()


def _constant_loss_scenario(path: Path, start_s: float = LOSS_START_S) -> Path:
    doc = {"name": "hover_constant_loss", "description": "hover, a constant partial thrust loss (test)",
           "duration_s": 120.0, "seed": 5, "controller": "normal", "vehicle": {"profile": "pelican"},
           "rates": {"physics_hz": 1000, "control_hz": 500, "output_hz": 100},
           "initial": {"pos_m": [0.0, 0.0, HOVER_M]},
           "trajectory": {"kind": "hover", "pos_m": [0.0, 0.0, HOVER_M]},
           "faults": [{"target": "thrust", "kind": "offset", "waveform": "constant", "amplitude": LOSS_N,
                       "start_s": start_s}]}
    path.write_text(tomli_w.dumps(doc))
    return path


def _sim_time_at_wall_s(tlog: Path, wall_s: float) -> float:
    """The newest FTC_SIM_TRUTH time (sim s) the recorder had received by ``wall_s`` (unix)."""
    buf = tlog.read_bytes()
    best = 0.0
    mav = mavftc.MAVLink(None)
    for rec in framer.iter_tlog(buf, 0):
        p = rec.packet
        if p.msg_id != mavftc.MAVLINK_MSG_ID_FTC_SIM_TRUTH:
            continue
        if rec.t_usec / US_PER_S > wall_s:
            break
        m: Any = mav.decode(bytearray(buf[p.start:p.end]))
        best = m.time_boot_ms / MS_PER_S
    return best


@pytest.mark.parametrize("case", ["rectangle_serious", "constant_loss"])
def test_killed_companion_while_compensating_failsafe_lands(tmp_path: Path, pairs: list[Pair],
                                                           case: str) -> None:
    if case == "rectangle_serious":
        scenario: Path | str = "rectangle_serious"
        duration_s, speedup = 175.0, 10.0
    else:
        scenario, duration_s, speedup = _constant_loss_scenario(tmp_path / "constant_loss.toml"), 90.0, 10.0
    pair = Pair(tmp_path, scenario, speedup, duration_s)
    pairs.append(pair)
    pair.start_monitor()
    comp = pair.start_companion("companion")
    sitl = pair.start_sitl()
    cf = pair.files("companion")
    _wait_for("Compensation: AFTC", _has_text(cf["events"], "Compensation: AFTC"))
    os.kill(comp.pid, signal.SIGKILL)
    killed_at = time.time()
    assert comp.popen.wait(timeout=5.0) == -signal.SIGKILL
    mf = pair.files("monitor")
    failsafe = _wait_for("the SITL's failsafe STATUSTEXT", _has_text(mf["events"], "Failsafe"))
    sitl.popen.wait(timeout=3 * duration_s / speedup + 60.0)
    pair.stop()

    # The killed companion's files: complete up to the kill.
    k_sim_s = _sim_time_at_wall_s(mf["tlog"], killed_at)
    assert k_sim_s > 0.0
    assert killed_at - _tlog_last_wall_s(cf["tlog"]) <= FILES_WITHIN_S
    trace = read_trace(cf["trace"])
    assert (k_sim_s - trace["t_boot_ms"][-1] / MS_PER_S) / speedup <= FILES_WITHIN_S
    assert _events(cf["events"])  # every complete line parses (checked in _events)

    # The vehicle, from the recorder: failsafe after the kill, soft landing, disarmed.
    assert failsafe[0] / MS_PER_S > k_sim_s - 1.0, failsafe
    data = read_pair(tmp_path / "monitor")
    td = touchdown(data.truth_t_s, data.truth_pos_m[:, 2], data.truth_vel_m_s[:, 2], after_s=k_sim_s)
    stale = _has_text(mf["events"], "Compensation stale")()
    print(f"{case}: killed at {k_sim_s:.2f} s (sim), stale {stale}, failsafe {failsafe}, touchdown {td}, "
          f"crashed {bool(data.truth_crashed.any())}, armed at end {data.armed_at_end}")
    assert td is not None, "no touchdown after the kill"
    assert td.speed_m_s <= TOUCHDOWN_SPEED_MAX_M_S, td
    assert not data.truth_crashed.any()
    assert data.armed_at_end is False


def _compensation_states(tlog: Path) -> list[Any]:
    """Every FTC_COMPENSATION_STATE the recorder received, in order."""
    buf = tlog.read_bytes()
    mav = mavftc.MAVLink(None)
    return [mav.decode(bytearray(buf[rec.packet.start:rec.packet.end])) for rec in framer.iter_tlog(buf, 0)
            if rec.packet.msg_id == mavftc.MAVLINK_MSG_ID_FTC_COMPENSATION_STATE]


def test_restarted_companion_resumes_without_false_detection(tmp_path: Path, pairs: list[Pair]) -> None:
    # Slow enough that a new companion is up (imports, ~2–4 s of wall time here) before the SITL's
    # 3 s (sim) companion-loss timeout.
    speedup = 0.5
    scenario = _constant_loss_scenario(tmp_path / "constant_loss.toml", RESTART_LOSS_START_S)
    pair = Pair(tmp_path, scenario, speedup, duration_s=RESTART_LOSS_START_S + RESTART_AFTER_LOSS_S)
    pairs.append(pair)
    pair.start_monitor()
    comp = pair.start_companion("first")
    sitl = pair.start_sitl()
    first = pair.files("first")
    aftc = _wait_for("Compensation: AFTC", _has_text(first["events"], "Compensation: AFTC"),
                     timeout_s=EVENT_TIMEOUT_S / speedup)

    def compensated_a_while() -> bool:
        t = read_trace(first["trace"])["t_boot_ms"]
        return len(t) > 0 and t[-1] >= aftc[0] + COMPENSATING_FOR_S * MS_PER_S

    _wait_for("compensation in force for a while", compensated_a_while, timeout_s=EVENT_TIMEOUT_S / speedup)
    os.kill(comp.pid, signal.SIGKILL)
    killed_at = time.time()
    comp.popen.wait(timeout=5.0)
    pair.start_companion("second")
    sitl.popen.wait(timeout=4 * pair.duration_s / speedup + 60.0)
    pair.stop()

    second = _events(pair.files("second")["events"])
    monitor = _events(pair.files("monitor")["events"])
    mf = pair.files("monitor")
    k_ms = _sim_time_at_wall_s(mf["tlog"], killed_at) * MS_PER_S
    detections = [e for e in second if e.get("type") == "detection"]
    resumes = [e for e in second if e.get("type") == "resume"]
    asked = [e for e in second if e.get("type") == "command"
             and e.get("params", [None])[0] == mavftc.MAVLINK_MSG_ID_FTC_COMPENSATION_STATE]
    data = read_pair(tmp_path / "monitor")
    td = touchdown(data.truth_t_s, data.truth_pos_m[:, 2], data.truth_vel_m_s[:, 2], after_s=k_ms / MS_PER_S)
    figures = {"detections": len(detections), "touchdown": td,
               "asked_after_kill_ms": asked[0]["t_boot_ms"] - k_ms if asked else None,
               "resumed_after_asking_ms": resumes[0]["t_boot_ms"] - asked[0]["t_boot_ms"]
               if asked and resumes else None}
    print(f"restarted companion (sim time): {figures}")
    assert not detections, f"a new detection from the compensated plant: {detections}"
    failsafes = [t for t in _statustexts(monitor) if t[1].startswith("Failsafe")]
    assert not failsafes, f"the SITL's failsafe took over: {failsafes}"
    # Taken over from the SITL's answer, before the wait for it ran out, and nothing decided afresh.
    assert asked and len(resumes) == 1, (asked, resumes)
    assert resumes[0]["strategy"] == "AFTC" and resumes[0]["u_offset"][0] == pytest.approx(-LOSS_N, abs=1.0)
    assert resumes[0]["t_boot_ms"] - asked[0]["t_boot_ms"] < STATE_WAIT_MS
    strategies = [e.get("strategy") for e in second if e.get("type") == "strategy"]
    assert all(s == "AFTC" for s in strategies), strategies
    # What the SITL flew with after the restart: the second companion's AFTC offsets, never a gap.
    after = [m for m in _compensation_states(mf["tlog"]) if m.time_boot_ms >= resumes[0]["t_boot_ms"]]
    assert after, "no FTC_COMPENSATION_STATE after the resume"
    assert all(m.strategy == mavftc.MAVFTC_STRATEGY_AFTC and m.failsafe == 0 for m in after)
    assert all(abs(m.u_offset[0] + LOSS_N) < 1.0 for m in after), [m.u_offset[0] for m in after]
    assert not data.truth_crashed.any()
    assert td is None, td  # it never came down
    assert abs(data.truth_pos_m[-1, 2] - HOVER_M) < 1.0  # still holding its hover after the restart


def test_killed_sitl_is_reported_lost_within_2_s(tmp_path: Path, pairs: list[Pair]) -> None:
    pair = Pair(tmp_path, "scenario1_f2", speedup=5.0, duration_s=150.0)
    pairs.append(pair)
    pair.start_monitor()
    comp = pair.start_companion("companion")
    sitl = pair.start_sitl()
    cf = pair.files("companion")
    # > 100 rows of ~120 bytes before the kill, so that the check of the rows after it can fail
    _wait_for("samples in the trace", lambda: cf["trace"].exists() and cf["trace"].stat().st_size > 30_000)
    os.kill(sitl.pid, signal.SIGKILL)
    killed_at = time.monotonic()

    def lost() -> bool:
        return any(e.get("type") == "link" and e.get("state") == "lost" for e in _events(cf["events"]))

    _wait_for("the link reported lost", lost, timeout_s=10.0)
    assert time.monotonic() - killed_at <= LINK_LOST_WITHIN_S
    assert comp.stop() == 0
    pair.stop()
    events = _events(cf["events"])
    assert events[-1].get("type") == "stop", events[-1]  # closed cleanly: every file complete
    trace = read_trace(cf["trace"])
    assert len(trace["t_boot_ms"]) > 100
