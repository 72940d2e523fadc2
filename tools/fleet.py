"""``python -m tools.fleet N``: N SITL + companion pairs on one zenoh router, watched as one fleet.

Owns: the fleet's order of a run — one in-process zenoh router (:func:`tools.router.open_router`,
loopback, a free port), optionally the monitor (``python -m tools.monitor``) on this terminal,
then N pairs, each flown by :func:`tools.pair.run_pair` in its own thread with a distinct
system id and name (``v1`` … ``vN``, the SITL publishing its truth) into ``DIR/vK/`` — sampling
every child's CPU from ``/proc`` while it runs, stopping everything at the end, on Ctrl-C or on
an error, and the fleet summary (``DIR/fleet.json``, ``DIR/summary.md``): samples received and
dropped per vehicle (the companion's ``stop`` event), the SITL's deadline misses and real-time
factor (its ``--stats-json``), the longest gap between the autopilot's and the companion's
HEARTBEATs (the companion's tlog: as received, as sent), CPU per process. A vehicle holds real
time with every sample received, none dropped, the SITL at real time and no heartbeat late.
Must not touch: how one pair is started, watched or read (:mod:`tools.pair` and its parts), the
processes' flight code, the monitor's view.

Usage::

    python -m tools.fleet N --out DIR [--scenario NAME] [--speedup X] [--duration S] [--monitor]
                          [--strategy auto|none|pftc|aftc] [--vehicle PROFILE] [--reports]

Exit code 0 when every pair ran to the end, 1 when one failed (its message is in the summary),
2 for bad arguments, 130 on Ctrl-C (every process stopped; what was recorded stays in DIR).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from companion.link.records import COMPANION_COMPONENT_ID
from tools.compile_kernels import pair_kernels
from tools.heartbeat_gaps import heartbeat_gaps
from tools.pair import (
    REPO,
    PairConfig,
    PairConfigError,
    PairRun,
    Strategy,
    md_cell,
    read_events,
    run_pair,
    write_pair_report,
)
from tools.pair_inputs import STALL_S
from tools.pair_processes import launched
from tools.pair_records import AUTOPILOT_COMPID
from tools.router import open_router

#: the fleet flies paced at real time unless told otherwise (the point is to hold it)
DEFAULT_SPEEDUP = 1.0
DEFAULT_SCENARIO = "rectangle_fault_free"
#: sim seconds a fleet flies unless told (long enough for steady rates, short enough to bench)
DEFAULT_DURATION_S = 30.0
#: the telemetry rate the companion asks for (its --stream-rate default) [Hz]
STREAM_HZ = 100.0
#: the kinds of the companion's ``stop`` event's ``dropped`` that lost a sample (as the link's
#: ``LinkStats.dropped_samples`` counts them; ``late`` parts and samples while lost are not drops)
DROPPED_KINDS = ("duplicate", "out_of_order", "non_finite", "incomplete")
#: how often the children's CPU times are read from /proc [wall s]
CPU_SAMPLE_S = 1.0
#: CPU before this long after a process started is start-up (imports, compile cache), not its load
CPU_WARMUP_S = 5.0
#: a vehicle holds real time when the SITL's sim/wall ratio is at least this ...
REALTIME_MIN = 0.98
#: ... and the companion received at least this share of the samples the flight's sim time holds
RECEIVED_MIN = 0.98
#: every heartbeat on time: no gap between two HEARTBEATs of the autopilot (as the companion
#: received them) or of the companion (as it sent them) longer than this, in periods of 1 s of
#: sim time (so 1.1 s of wall time at real time) [periods]
HEARTBEAT_LATE_PERIODS = 1.1
#: how long one pair may take to start its companion before the next pair starts anyway [wall s]:
#: pairs start one after another (N companions importing at once would starve each other past
#: their start-up timeout); each SITL then loads its kernels while the next pair starts
PAIR_START_WAIT_S = 60.0
#: wall seconds of start-up a SITL may need per pair starting beside it, added to the pair's
#: hang watchdog (no companion output while the SITL loads is not a hang)
START_ALLOWANCE_PER_PAIR_S = 3.0
#: how long the monitor gets to print its exit summary after SIGTERM
MONITOR_GRACE_S = 5.0
#: the kernel's clock ticks per second, for /proc/PID/stat's utime and stime
CLOCK_TICKS_HZ = os.sysconf("SC_CLK_TCK")
#: utime and stime in /proc/PID/stat, counted after the command's closing parenthesis (fields 14, 15)
STAT_UTIME, STAT_STIME = 11, 12


class FleetError(ValueError):
    """Bad fleet arguments."""


def proc_cpu_s(pid: int) -> float | None:
    """User + system CPU seconds of a live process (None once it is gone)."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text[text.rindex(")") + 2:].split()
    return (int(fields[STAT_UTIME]) + int(fields[STAT_STIME])) / CLOCK_TICKS_HZ


@dataclass
class CpuTrack:
    """CPU samples of one process: total, and the steady share of a core after start-up."""

    pid: int
    started_wall_s: float
    first: tuple[float, float] | None = None  # (wall s, cpu s) at the first sample after warm-up
    last: tuple[float, float] | None = None

    def sample(self, now_s: float) -> bool:
        """Read the process's CPU; False once it is gone."""
        cpu = proc_cpu_s(self.pid)
        if cpu is None:
            return False
        if self.first is None and now_s - self.started_wall_s >= CPU_WARMUP_S:
            self.first = (now_s, cpu)
        self.last = (now_s, cpu)
        return True

    @property
    def cpu_s(self) -> float | None:
        return None if self.last is None else self.last[1]

    @property
    def steady_cores(self) -> float | None:
        if self.first is None or self.last is None or self.last[0] <= self.first[0]:
            return None
        return (self.last[1] - self.first[1]) / (self.last[0] - self.first[0])


@dataclass(frozen=True)
class FleetConfig:
    n: int
    out: Path
    scenario: str = DEFAULT_SCENARIO
    speedup: float = DEFAULT_SPEEDUP
    duration_s: float | None = DEFAULT_DURATION_S
    strategy: Strategy = Strategy.AUTO
    vehicle: str = "pelican"
    monitor: bool = False
    monitor_log: bool = False
    reports: bool = False
    timeout_s: float | None = None


def vehicle_name(sysid: int) -> str:
    """The key chunk both processes of a pair use (the companion's and the SITL's default)."""
    return f"v{sysid}"


def pair_config(cfg: FleetConfig, sysid: int, router: str) -> PairConfig:
    """Pair ``sysid``'s run: its own directory, system id and name, both processes on the router."""
    name = vehicle_name(sysid)
    out = cfg.out / name
    zenoh = ("--zenoh-connect", router)
    return PairConfig(scenario=cfg.scenario, out=out, speedup=cfg.speedup, strategy=cfg.strategy,
                      vehicle=cfg.vehicle, duration_s=cfg.duration_s, timeout_s=cfg.timeout_s,
                      stall_s=STALL_S + START_ALLOWANCE_PER_PAIR_S * cfg.n,
                      companion_args=("--sysid", str(sysid), "--name", name, *zenoh),
                      sitl_args=("--sysid", str(sysid), "--name", name, *zenoh, "--zenoh-truth",
                                 "--stats-json", str(out / "sitl_stats.json")))


@dataclass
class VehicleResult:
    """One vehicle's line of the fleet summary."""

    name: str
    ok: bool
    error: str | None
    duration_s: float
    samples: int | None
    dropped: dict[str, int]
    gaps: int | None
    deadline_misses: int | None
    realtime_factor: float | None
    cpu: dict[str, CpuTrack] = field(default_factory=dict)
    #: the longest gap between HEARTBEATs [wall s] by sender ("autopilot", "companion"), from the
    #: companion's tlog; None where it holds fewer than two of them
    heartbeat_gap_s: dict[str, float | None] = field(default_factory=dict)
    #: gaps longer than the late limit, both senders together (None: no tlog to read)
    heartbeats_late: int | None = None

    @property
    def expected_samples(self) -> int:
        return round(self.duration_s * STREAM_HZ)

    @property
    def dropped_total(self) -> int | None:
        if self.samples is None:
            return None
        return sum(self.dropped.get(k, 0) for k in DROPPED_KINDS) + (self.gaps or 0)

    @property
    def holds_real_time(self) -> bool:
        return (self.ok and self.samples is not None and self.dropped_total == 0
                and self.samples >= RECEIVED_MIN * self.expected_samples
                and self.realtime_factor is not None and self.realtime_factor >= REALTIME_MIN
                and self.heartbeats_late == 0)

    def to_json(self) -> dict[str, Any]:
        return {"name": self.name, "ok": self.ok, "error": self.error, "duration_s": self.duration_s,
                "samples": self.samples, "expected_samples": self.expected_samples,
                "dropped": self.dropped, "gaps": self.gaps, "dropped_total": self.dropped_total,
                "deadline_misses": self.deadline_misses, "realtime_factor": self.realtime_factor,
                "holds_real_time": self.holds_real_time,
                "heartbeat_gap_s": self.heartbeat_gap_s, "heartbeats_late": self.heartbeats_late,
                "cpu_s": {k: c.cpu_s for k, c in self.cpu.items()},
                "steady_cores": {k: c.steady_cores for k, c in self.cpu.items()}}


def heartbeat_timing(tlog: Path, sysid: int, speedup: float) -> tuple[dict[str, float | None], int | None]:
    """The longest HEARTBEAT gap of the autopilot and of the companion in a pair's tlog [wall s],
    and how many gaps of either were late; (empty, None) without a tlog. At a speedup of 0 (as
    fast as possible) nothing is late."""
    try:
        data = tlog.read_bytes()
    except OSError:
        return {}, None
    over_s = HEARTBEAT_LATE_PERIODS / speedup if speedup > 0 else math.inf
    longest: dict[str, float | None] = {}
    late = 0
    for who, compid in (("autopilot", AUTOPILOT_COMPID), ("companion", COMPANION_COMPONENT_ID)):
        g = heartbeat_gaps(data, (sysid, compid), over_s)
        longest[who] = None if g is None else g.longest_s
        late += 0 if g is None else g.over
    return longest, late


def vehicle_result(name: str, run: PairRun | None, error: str | None,
                   cpu: dict[str, CpuTrack]) -> VehicleResult:
    """Read what a pair left: the companion's stop event, the SITL's loop statistics and the
    HEARTBEATs in the companion's tlog."""
    out = run.config.out if run is not None else Path()
    stop = next((e for e in reversed(read_events(out / "events.jsonl")) if e.get("type") == "stop"), None)
    stats: dict[str, Any] = {}
    try:
        stats = json.loads((out / "sitl_stats.json").read_text())
    except (OSError, json.JSONDecodeError):
        pass
    if run is not None and run.error is not None:
        error = str(run.error).splitlines()[0]
    gap_s: dict[str, float | None] = {}
    late = None
    if run is not None:
        args = run.config.companion_args
        gap_s, late = heartbeat_timing(out / "companion.tlog", int(args[args.index("--sysid") + 1]),
                                       run.config.speedup)
    return VehicleResult(
        name=name, ok=error is None, error=error, duration_s=run.duration_s if run is not None else 0.0,
        samples=None if stop is None else int(stop.get("samples", 0)),
        dropped={} if stop is None else {k: int(v) for k, v in stop.get("dropped", {}).items()},
        gaps=None if stop is None else int(stop.get("gaps", 0)),
        deadline_misses=stats.get("deadline_misses"), realtime_factor=stats.get("realtime_factor"),
        cpu=cpu, heartbeat_gap_s=gap_s, heartbeats_late=late)


@dataclass
class FleetResult:
    config: FleetConfig
    router: str
    vehicles: list[VehicleResult]
    wall_s: float
    fleet_cpu: CpuTrack
    monitor_cpu: CpuTrack | None = None
    interrupted: bool = False
    peak_sitls: int = 0

    @property
    def ok(self) -> bool:
        return not self.interrupted and all(v.ok for v in self.vehicles)

    @property
    def holds_real_time(self) -> bool:
        return self.ok and all(v.holds_real_time for v in self.vehicles)

    def cores(self, process: str) -> float:
        """The steady share of a core all processes of a kind took together."""
        return sum(v.cpu[process].steady_cores or 0.0 for v in self.vehicles if process in v.cpu)

    def to_json(self) -> dict[str, Any]:
        c = self.config
        return {"n": c.n, "scenario": c.scenario, "speedup": c.speedup, "duration_s": c.duration_s,
                "strategy": c.strategy.value, "vehicle": c.vehicle, "router": self.router,
                "wall_s": round(self.wall_s, 2), "ok": self.ok, "interrupted": self.interrupted,
                "holds_real_time": self.holds_real_time, "peak_sitls_running": self.peak_sitls,
                "cores": {"sitl": self.cores("sitl"), "companion": self.cores("companion"),
                          "fleet": self.fleet_cpu.steady_cores,
                          "monitor": None if self.monitor_cpu is None else self.monitor_cpu.steady_cores},
                "vehicles": [v.to_json() for v in self.vehicles]}


def table_md(head: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(md_cell(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def _cell(x: float | int | None, fmt: str = "") -> str:
    return "-" if x is None else format(x, fmt)


def summary_markdown(res: FleetResult) -> str:
    rows = []
    for v in res.vehicles:
        sitl, comp = v.cpu.get("sitl"), v.cpu.get("companion")
        rows.append([v.name, "yes" if v.holds_real_time else "no",
                     f"{_cell(v.samples)} / {v.expected_samples}",
                     _cell(v.dropped_total), _cell(v.deadline_misses), _cell(v.realtime_factor, ".3f"),
                     " / ".join(_cell(v.heartbeat_gap_s.get(k), ".2f") for k in ("autopilot", "companion")),
                     _cell(sitl.steady_cores if sitl else None, ".3f"),
                     _cell(comp.steady_cores if comp else None, ".3f"),
                     _cell(sitl.cpu_s if sitl else None, ".1f"), _cell(comp.cpu_s if comp else None, ".1f"),
                     v.error or ""])
    c = res.config
    head = ["vehicle", "real time", "samples / expected", "dropped", "deadline misses", "sim/wall",
            "longest heartbeat gap s (autopilot / companion)",
            "SITL cores", "companion cores", "SITL CPU s", "companion CPU s", "error"]
    lines = [f"# Fleet of {c.n}: {c.scenario}, {_cell(c.duration_s, 'g')} s at speedup {c.speedup:g}", "",
             f"Router {res.router}; wall {res.wall_s:.1f} s; at most {res.peak_sitls} SITLs ran at once; "
             f"{'holds real time with 0 drops' if res.holds_real_time else 'does NOT hold real time'}"
             f"{' (interrupted)' if res.interrupted else ''}.", "",
             f"Steady CPU (after {CPU_WARMUP_S:g} s of start-up), in cores: SITLs {res.cores('sitl'):.2f}, "
             f"companions {res.cores('companion'):.2f}, this process (router, watchers) "
             f"{_cell(res.fleet_cpu.steady_cores, '.2f')}"
             + ("" if res.monitor_cpu is None else f", monitor {_cell(res.monitor_cpu.steady_cores, '.2f')}")
             + ".", "", table_md(head, rows), ""]
    return "\n".join(lines)


class Fleet:
    """The running fleet: its router, monitor and pairs; :meth:`stop` ends every process."""

    def __init__(self, cfg: FleetConfig) -> None:
        if cfg.n < 1:
            raise FleetError("N must be >= 1")
        self.cfg = cfg
        self._stopping = threading.Event()
        self._lock = threading.Lock()
        self._pids: dict[str, dict[str, int]] = {}
        self.cpu: dict[str, dict[str, CpuTrack]] = {}
        self.runs: dict[str, PairRun] = {}
        self.errors: dict[str, str] = {}
        self.monitor: subprocess.Popen[bytes] | None = None
        self.monitor_cpu: CpuTrack | None = None
        #: the most SITLs running at one CPU sample: pairs start one after another, so a fleet
        #: whose flights are shorter than its start-up never has all N in the air at once
        self.peak_sitls = 0

    # -- the pairs' threads ----------------------------------------------------------------
    def _started(self, name: str, pids: dict[str, int]) -> None:
        now = time.monotonic()
        with self._lock:
            self._pids[name] = dict(pids)
            self.cpu[name] = {k: CpuTrack(pid, now) for k, pid in pids.items()}
        if self._stopping.is_set():  # started after a Ctrl-C: end it at once
            self._signal_pair(pids)

    def _fly(self, name: str, pcfg: PairConfig) -> None:
        try:
            self.runs[name] = run_pair(pcfg, on_started=lambda pids: self._started(name, pids))
        except PairConfigError as e:
            self.errors[name] = str(e)
        except Exception as e:  # noqa: BLE001 - one pair's failure is its row, not the fleet's end
            self.errors[name] = f"{type(e).__name__}: {e}"

    @staticmethod
    def _signal_pair(pids: dict[str, int]) -> None:
        # The SITL only: run_pair sees it end as at the end of its flight, and stops the companion
        # itself after the drain (SIGTERM, then SIGKILL), its records flushed.
        try:
            os.kill(pids["sitl"], signal.SIGTERM)
        except (KeyError, ProcessLookupError):
            pass

    def stop(self) -> None:
        """End every pair: its SITL now, its companion by run_pair after it (the monitor: in run)."""
        self._stopping.set()
        with self._lock:
            pids = list(self._pids.values())
        for p in pids:
            self._signal_pair(p)

    def _sample_cpu(self) -> None:
        now = time.monotonic()
        with self._lock:
            tracks = [(kind, t) for d in self.cpu.values() for kind, t in d.items()]
        alive = [kind for kind, t in tracks if t.sample(now)]
        self.peak_sitls = max(self.peak_sitls, alive.count("sitl"))
        if self.monitor_cpu is not None:
            self.monitor_cpu.sample(now)

    def _watch(self, threads: list[threading.Thread], fleet_cpu: CpuTrack) -> None:
        """One CPU sample of everything, then wait up to a sample period for the pairs."""
        fleet_cpu.sample(time.monotonic())
        self._sample_cpu()
        for th in threads:
            th.join(timeout=CPU_SAMPLE_S / len(threads))

    def _wait_started(self, th: threading.Thread, name: str, fleet_cpu: CpuTrack) -> None:
        """Until the pair's companion is up and its SITL started (or the pair ended, or waited long)."""
        deadline = time.monotonic() + PAIR_START_WAIT_S
        while th.is_alive() and time.monotonic() < deadline and not self._stopping.is_set():
            with self._lock:
                if name in self._pids:
                    return
            self._watch([th], fleet_cpu)

    def _start_monitor(self, router: str) -> None:
        cmd = [sys.executable, "-m", "tools.monitor", "--connect", router,
               "--record", str(self.cfg.out / "monitor.jsonl")]
        if self.cfg.monitor_log:
            cmd.append("--log")
        env = dict(os.environ, PYTHONPATH=str(REPO))
        # stdout stays this terminal's: the monitor draws its live table there; like a pair's
        # processes it ends with us however we end
        self.monitor = subprocess.Popen(launched(cmd), cwd=REPO, env=env, start_new_session=True)
        self.monitor_cpu = CpuTrack(self.monitor.pid, time.monotonic())

    def _stop_monitor(self) -> None:
        m = self.monitor
        if m is None or m.poll() is not None:
            return
        m.send_signal(signal.SIGTERM)
        try:
            m.wait(timeout=MONITOR_GRACE_S)
        except subprocess.TimeoutExpired:
            m.kill()
            m.wait(timeout=MONITOR_GRACE_S)

    # -- the run ---------------------------------------------------------------------------
    def run(self) -> FleetResult:
        cfg = self.cfg
        cfg.out.mkdir(parents=True, exist_ok=True)
        t0 = time.monotonic()
        fleet_cpu = CpuTrack(os.getpid(), t0)
        pair_kernels()
        session, locators = open_router()
        router = locators[0]
        threads: list[threading.Thread] = []
        interrupted = False
        try:
            if cfg.monitor:
                self._start_monitor(router)
            for sysid in range(1, cfg.n + 1):
                if self._stopping.is_set():
                    break
                name = vehicle_name(sysid)
                pcfg = pair_config(cfg, sysid, router)
                th = threading.Thread(target=self._fly, args=(name, pcfg), name=f"pair-{name}")
                th.start()
                threads.append(th)
                self._wait_started(th, name, fleet_cpu)
            while any(th.is_alive() for th in threads):
                self._watch(threads, fleet_cpu)
        except KeyboardInterrupt:
            interrupted = True
        finally:
            self.stop()
            for th in threads:
                th.join()
            self._stop_monitor()
            session.close()
        names = [vehicle_name(k) for k in range(1, cfg.n + 1)]
        vehicles = [vehicle_result(n, self.runs.get(n), self.errors.get(n), self.cpu.get(n, {}))
                    for n in names]
        res = FleetResult(cfg, router, vehicles, time.monotonic() - t0, fleet_cpu, self.monitor_cpu,
                          interrupted, self.peak_sitls)
        (cfg.out / "fleet.json").write_text(json.dumps(res.to_json(), indent=2))
        (cfg.out / "summary.md").write_text(summary_markdown(res))
        if cfg.reports and not interrupted:
            for run in self.runs.values():
                write_pair_report(run)
        return res


def run_fleet(cfg: FleetConfig) -> FleetResult:
    """Fly the fleet; every process it started is stopped when this returns or raises."""
    return Fleet(cfg).run()


def _raise_interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m tools.fleet", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("n", type=int, help="number of SITL + companion pairs")
    ap.add_argument("--out", required=True, type=Path, help="output directory (DIR/vK/ per vehicle)")
    ap.add_argument("--scenario", default=DEFAULT_SCENARIO,
                    help=f"scenario every vehicle flies (default {DEFAULT_SCENARIO})")
    ap.add_argument("--speedup", type=float, default=DEFAULT_SPEEDUP,
                    help=f"sim seconds per wall second (default {DEFAULT_SPEEDUP:g}: real time)")
    ap.add_argument("--duration", type=float, default=DEFAULT_DURATION_S,
                    help=f"sim seconds to fly (default {DEFAULT_DURATION_S:g})")
    ap.add_argument("--timeout", type=float, default=None, help="wall budget per pair in s")
    ap.add_argument("--strategy", choices=[s.value for s in Strategy], default="auto")
    ap.add_argument("--vehicle", default="pelican", help="vehicle profile (default pelican)")
    ap.add_argument("--monitor", action="store_true",
                    help="show the monitor's live table on this terminal (recorded to DIR/monitor.jsonl)")
    ap.add_argument("--monitor-log", action="store_true", help="the monitor writes plain rows (--log)")
    ap.add_argument("--reports", action="store_true", help="also write each pair's report.md and figures")
    return ap


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    a = ap.parse_args(argv)
    if a.n < 1:
        ap.error("N must be >= 1")
    if a.speedup <= 0.0:
        ap.error("--speedup must be > 0 (a fleet runs paced)")
    cfg = FleetConfig(n=a.n, out=a.out, scenario=a.scenario, speedup=a.speedup, duration_s=a.duration,
                      strategy=Strategy(a.strategy), vehicle=a.vehicle, monitor=a.monitor or a.monitor_log,
                      monitor_log=a.monitor_log, reports=a.reports, timeout_s=a.timeout)
    signal.signal(signal.SIGTERM, _raise_interrupt)
    res = run_fleet(cfg)
    print(summary_markdown(res))
    if res.interrupted:
        print(f"tools.fleet: interrupted; every process stopped; records in {a.out}", file=sys.stderr)
        return 130
    return 0 if res.ok else 1


__all__ = ["CpuTrack", "Fleet", "FleetConfig", "FleetError", "FleetResult", "VehicleResult", "main",
           "pair_config", "proc_cpu_s", "run_fleet", "summary_markdown", "vehicle_name"]


if __name__ == "__main__":
    raise SystemExit(main())
