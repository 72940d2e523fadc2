"""``python -m tools.pair``: one scenario flown by the SITL and the companion as two processes.

Owns: starting ``python -m sitl serve`` and ``python -m companion`` joined by MAVLink over UDP on
127.0.0.1 (an ephemeral port), watching them (crash, hang, timeout, Ctrl-C), stopping both
whatever happens (SIGTERM, then SIGKILL), reading back what they recorded (the companion's events,
trace and tlog; the simulator's truth arrives as FTC_SIM_TRUTH inside that tlog) into arrays on
the autopilot clock, and writing ``DIR/report.md`` with metrics and figures for the run.
Must not touch: the simulator, the companion's logic, the metrics' math (:mod:`tools.metrics`)
or the drawing (:mod:`tools.figures`).

Usage::

    python -m tools.pair SCENARIO --out DIR [--speedup X] [--timeout S] [--duration S]
                         [--strategy auto|none|pftc|aftc] [--vehicle PROFILE] [--bounds FILE]

Strategies (what is compared in the paper's §5.2 figures):

- ``auto``: the companion as shipped: severity decides (NA → nothing, PFTA → PFTC,
  AFTA → compensation, beyond → fault parking).
- ``none``: the companion only watches (``--adapter none``): it detects, estimates and isolates
  but commands nothing; the SITL flies its normal controller. The §5.1 estimation runs use it.
- ``pftc``: as ``none``, with the SITL flying the PFTC controller (eq. 42) from the start
  (a copy of the scenario with ``controller = "pftc"`` is written to DIR).
- ``aftc``: compensation as soon as a fault is seen: a copy of the bounds file with the thrust
  NA and PFTA bounds at 0.1 N, so any |f̂_T| beyond that is AFTA; the parking bound is kept.

Files in DIR: ``events.jsonl``, ``trace.csv``, ``companion.tlog`` (the companion's), the two
processes' ``*.stdout.log`` / ``*.stderr.log``, ``pair.json`` (what was run, exit codes, wall
time), ``report.md`` and ``fig_*.png``. Exit code 0 when both processes ran to the end, 1 when one
crashed or hung (the message names it and quotes its last stderr lines; the files recorded so
far stay and the report says what failed), 2 for bad arguments, 130 on Ctrl-C.

Time: every number in the report is computed on the autopilot's ``time_boot_ms``; wall time is
used only for pacing, timeouts and the hang watchdog, so results do not depend on --speedup.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

import numpy as np

from companion.model.frames import euler_mavlink_to_model, ned_to_nwu

if TYPE_CHECKING:
    from sitl.scenario import Scenario

REPO = Path(__file__).resolve().parents[1]

#: how long the companion may take to import pymavlink/numpy and write its ``start`` event
START_TIMEOUT_S = 30.0
#: wall seconds without any new companion output (while both run) before the run counts as hung
STALL_S = 20.0
#: wall time the companion gets after the SITL's last frame to drain its socket
DRAIN_S = 0.5
#: |f̂_T| beyond which ``--strategy aftc`` compensates (well above the fault-free estimate's noise)
AFTC_FORCE_BOUND_N = 0.1


class Strategy(StrEnum):
    AUTO = "auto"
    NONE = "none"
    PFTC = "pftc"
    AFTC = "aftc"


class PairError(RuntimeError):
    """One of the two processes crashed, hung or could not start; names it and quotes its log."""

    def __init__(self, process: str, reason: str, log_tail: list[str] | None = None) -> None:
        self.process = process
        self.reason = reason
        self.log_tail = list(log_tail or [])
        tail = "\n".join(f"    {line}" for line in self.log_tail) or "    (nothing)"
        super().__init__(f"{process}: {reason}\n  last lines of the {process}'s stderr:\n{tail}")


class PairTimeout(PairError, TimeoutError):
    """The run did not finish within its wall-clock budget, or a process stopped making progress."""


class PairConfigError(ValueError):
    """Bad arguments for a pair run (a scenario or bounds file that cannot be read or adapted)."""


@dataclass(frozen=True)
class PairConfig:
    scenario: str
    out: Path
    speedup: float = 20.0
    strategy: Strategy = Strategy.AUTO
    vehicle: str = "pelican"
    duration_s: float | None = None  # None: the scenario's
    timeout_s: float | None = None  # None: 3 × duration / speedup + 60 s
    bounds: Path | None = None  # None: the vehicle's shipped bounds file
    companion_args: tuple[str, ...] = ()
    sitl_args: tuple[str, ...] = ()
    stall_s: float = STALL_S

    def wall_budget_s(self, duration_s: float) -> float:
        if self.timeout_s is not None:
            return self.timeout_s
        return 3.0 * duration_s / max(self.speedup, 1.0) + 60.0


@dataclass
class PairRun:
    """What a run did: paths, exit codes, wall time, and the failure if there was one."""

    config: PairConfig
    scenario_path: Path
    duration_s: float
    port: int = 0
    sitl_rc: int | None = None
    companion_rc: int | None = None
    wall_s: float = 0.0
    error: PairError | None = None
    files: dict[str, Path] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.error is None

    def to_json(self) -> dict[str, Any]:
        c = self.config
        return {"scenario": c.scenario, "scenario_file": str(self.scenario_path),
                "strategy": c.strategy.value,
                "speedup": c.speedup, "duration_s": self.duration_s, "vehicle": c.vehicle,
                "bounds": None if c.bounds is None else str(c.bounds), "port": self.port,
                "sitl_rc": self.sitl_rc, "companion_rc": self.companion_rc, "wall_s": round(self.wall_s, 2),
                "error": None if self.error is None else {"process": self.error.process,
                                                          "reason": self.error.reason,
                                                          "log_tail": self.error.log_tail},
                "files": {k: str(v) for k, v in self.files.items()}}


# -- processes ---------------------------------------------------------------------------------
def free_udp_port() -> int:
    """An ephemeral port on 127.0.0.1 (bound to 0, then released; the companion binds it next)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def tail_lines(path: Path, n: int = 12) -> list[str]:
    try:
        text = path.read_text(errors="replace")
    except OSError:
        return []
    return [line for line in text.splitlines() if line.strip()][-n:]


class _Proc:
    """A child process with its stdout/stderr in files; :meth:`stop` always ends it."""

    def __init__(self, name: str, cmd: list[str], out: Path) -> None:
        self.name = name
        self.cmd = cmd
        self.stdout_path = out / f"{name}.stdout.log"
        self.stderr_path = out / f"{name}.stderr.log"
        self._files: list[IO[str]] = [open(self.stdout_path, "w"), open(self.stderr_path, "w")]  # noqa: SIM115
        env = dict(os.environ, PYTHONPATH=str(REPO), PYTHONUNBUFFERED="1")
        # Own session: a Ctrl-C in the terminal reaches only us, and we stop the children in order
        # (SIGTERM lets each flush and close its files).
        self.popen = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=self._files[0], stderr=self._files[1],
                                      start_new_session=True)

    @property
    def pid(self) -> int:
        return int(self.popen.pid)

    def poll(self) -> int | None:
        return self.popen.poll()

    def stderr_tail(self, n: int = 12) -> list[str]:
        return tail_lines(self.stderr_path, n) or tail_lines(self.stdout_path, n)

    def stop(self, grace_s: float = 5.0) -> int:
        p = self.popen
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
            try:
                p.send_signal(signal.SIGCONT)  # a stopped (SIGSTOP) process must run to handle SIGTERM
            except ProcessLookupError:
                pass
            try:
                p.wait(timeout=grace_s)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=grace_s)
        for f in self._files:
            f.close()
        return int(p.returncode)


def _output_size(paths: list[Path]) -> int:
    total = 0
    for p in paths:
        try:
            total += p.stat().st_size
        except OSError:
            pass
    return total


def _last_event(path: Path) -> dict[str, Any] | None:
    lines = tail_lines(path, 1)
    if not lines:
        return None
    try:
        ev = json.loads(lines[-1])
    except json.JSONDecodeError:
        return None
    return ev if isinstance(ev, dict) else None


# -- derived inputs ----------------------------------------------------------------------------
def set_toml_line(text: str, key: str, value: str, table: str | None = None) -> str:
    """``key = value`` replaced in ``[table]`` (None: the top level); the line added if absent.

    Only for the flat files this project ships (one ``key = ...`` per line); comments are kept.
    """
    lines = text.splitlines()
    current: str | None = None
    start = 0 if table is None else None
    end = len(lines)
    for i, line in enumerate(lines):
        m = re.match(r"^\s*\[+([^\]]+)\]+\s*(#.*)?$", line)
        if m:
            if current == table and start is not None and i > start and end == len(lines):
                end = i
            current = m.group(1).strip()
            if current == table and start is None:
                start = i + 1
    if table is None:
        end = next((i for i, ln in enumerate(lines) if re.match(r"^\s*\[", ln)), len(lines))
        start = 0
    if start is None:
        raise PairConfigError(f"no [{table}] table to set {key} in")
    while end > start and not lines[end - 1].strip():
        end -= 1  # a new key goes after the table's last line, not after the blank line that ends it
    pat = re.compile(rf"^\s*{re.escape(key)}\s*=")
    for i in range(start, end):
        if pat.match(lines[i]):
            lines[i] = f"{key} = {value}"
            return "\n".join(lines) + "\n"
    lines.insert(end, f"{key} = {value}")
    return "\n".join(lines) + "\n"


def derive_scenario(cfg: PairConfig) -> Path:
    """The scenario file the SITL flies: the given one, or for ``pftc`` a copy with that controller."""
    from sitl.scenario import resolve_path

    src = resolve_path(cfg.scenario)
    if not src.exists():
        raise PairConfigError(f"no scenario {cfg.scenario!r} (a path, or a name in sitl/scenarios/)")
    if cfg.strategy is not Strategy.PFTC:
        return src
    dst = cfg.out / f"{src.stem}_pftc.toml"
    dst.write_text(set_toml_line(src.read_text(), "controller", '"pftc"'))
    return dst


def derive_bounds(cfg: PairConfig, text_overrides: dict[tuple[str, str], str] | None = None) -> Path | None:
    """The bounds file the companion reads (None: its default); ``aftc`` forces compensation."""
    overrides = dict(text_overrides or {})
    if cfg.strategy is Strategy.AFTC:
        b = AFTC_FORCE_BOUND_N
        overrides[("severity", "thrust_n")] = f"{{ na = {b}, pfta = {b}, afta = 10.0 }}"
    if not overrides:
        return cfg.bounds
    src = cfg.bounds if cfg.bounds is not None else REPO / "companion" / "bounds" / f"{cfg.vehicle}.toml"
    if not src.exists():
        raise PairConfigError(f"no bounds file {src} to derive from (give --bounds)")
    text = src.read_text()
    for (table, key), value in overrides.items():
        text = set_toml_line(text, key, value, table)
    dst = cfg.out / f"bounds_{cfg.strategy.value}.toml"
    dst.write_text(text)
    return dst


def scenario_duration_s(path: Path) -> float:
    """The scenario's duration; a scenario the pair cannot fly is a PairConfigError that says why."""
    from sitl.scenario import load_scenario

    sc = load_scenario(path)
    check_pair_flyable(sc)
    return float(sc.duration_s)


def check_pair_flyable(sc: Scenario) -> None:
    """A PairConfigError unless the scenario starts armed and airborne (what the runner can fly)."""
    ini = sc.initial
    if not (ini.armed and ini.pos_m[2] > 0.0):
        # `sitl serve` starts such a scenario disarmed on the ground and waits to be armed, like a
        # real autopilot; the pair runner sends no commands of its own, so nothing would fly.
        raise PairConfigError(
            f"scenario {sc.name!r} starts on the ground or disarmed (initial.pos_m z = {ini.pos_m[2]:g} m, "
            f"armed = {ini.armed}): the pair runner flies airborne scenarios (the paper's); fly this one "
            "with `python -m sitl serve` and arm it over MAVLink, or offline with `python -m sitl run`")


# -- the run -----------------------------------------------------------------------------------
def run_pair(cfg: PairConfig, on_started: Callable[[dict[str, int]], None] | None = None) -> PairRun:
    """Fly one scenario; never raises for a crashed/hung process (see :attr:`PairRun.error`).

    ``on_started`` is called with the two pids once both run (tests use it to kill or stop one).
    KeyboardInterrupt still propagates, after both processes are stopped.
    """
    out = cfg.out
    out.mkdir(parents=True, exist_ok=True)
    try:
        scenario_path = derive_scenario(cfg)
        bounds = derive_bounds(cfg)
        sdur = scenario_duration_s(scenario_path)  # also refuses a scenario the pair cannot fly
        duration_s = cfg.duration_s if cfg.duration_s is not None else sdur
    except (OSError, ValueError) as e:  # ConfigError and PairConfigError are ValueErrors
        raise PairConfigError(str(e)) from e
    run = PairRun(cfg, scenario_path, duration_s)
    files = {"events": out / "events.jsonl", "trace": out / "trace.csv", "tlog": out / "companion.tlog"}
    for p in files.values():
        p.unlink(missing_ok=True)  # stale files from an earlier run would read as this run's
    run.files = dict(files)
    run.port = free_udp_port()
    comp_cmd = [sys.executable, "-m", "companion", "--master", f"udpin:127.0.0.1:{run.port}",
                "--vehicle", cfg.vehicle, "--events", str(files["events"]), "--trace", str(files["trace"]),
                "--tlog", str(files["tlog"])]
    if bounds is not None:
        comp_cmd += ["--bounds", str(bounds)]
    if cfg.strategy in (Strategy.NONE, Strategy.PFTC):
        comp_cmd += ["--adapter", "none"]
    comp_cmd += list(cfg.companion_args)
    # Both processes fly the same profile: the SITL's scenario vehicle is overridden by --vehicle.
    sitl_cmd = [sys.executable, "-m", "sitl", "serve", "--scenario", str(scenario_path),
                "--vehicle", cfg.vehicle,
                "--out", f"udpout:127.0.0.1:{run.port}", "--speedup", f"{cfg.speedup:g}", "--truth",
                "--duration", f"{duration_s:g}", *cfg.sitl_args]
    wall0 = time.monotonic()
    comp: _Proc | None = None
    sitl: _Proc | None = None
    try:
        comp = _Proc("companion", comp_cmd, out)
        run.files.update(companion_stdout=comp.stdout_path, companion_stderr=comp.stderr_path)
        _wait_companion_started(comp, files["events"])
        sitl = _Proc("sitl", sitl_cmd, out)
        run.files.update(sitl_stdout=sitl.stdout_path, sitl_stderr=sitl.stderr_path)
        if on_started is not None:
            on_started({"companion": comp.pid, "sitl": sitl.pid})
        _watch(cfg, run, comp, sitl, files, wall0 + cfg.wall_budget_s(duration_s))
        time.sleep(DRAIN_S)
        if comp.poll() is not None:
            raise PairError("companion", f"exited with code {comp.poll()} before the SITL finished",
                            comp.stderr_tail())
    except PairError as e:
        run.error = e
    finally:
        if sitl is not None:
            run.sitl_rc = sitl.stop()
        if comp is not None:
            run.companion_rc = comp.stop()
        run.wall_s = time.monotonic() - wall0
        (out / "pair.json").write_text(json.dumps(run.to_json(), indent=2))
    if run.error is None and run.companion_rc not in (0, None):
        run.error = PairError("companion", f"exited with code {run.companion_rc} when stopped",
                              tail_lines(out / "companion.stderr.log"))
        (out / "pair.json").write_text(json.dumps(run.to_json(), indent=2))
    return run


def _wait_companion_started(comp: _Proc, events: Path) -> None:
    # The companion must listen before the SITL's first frame: its `start` event says it does.
    deadline = time.monotonic() + START_TIMEOUT_S
    while _output_size([events]) == 0:
        rc = comp.poll()
        if rc is not None:
            raise PairError("companion", f"exited with code {rc} during start-up", comp.stderr_tail())
        if time.monotonic() > deadline:
            raise PairTimeout("companion", f"wrote no start event within {START_TIMEOUT_S:g} s",
                              comp.stderr_tail())
        time.sleep(0.05)


def _watch(cfg: PairConfig, run: PairRun, comp: _Proc, sitl: _Proc, files: dict[str, Path],
           deadline: float) -> None:
    """Until the SITL ends its --duration: crash → PairError; no progress/timeout → PairTimeout."""
    watched = [files["events"], files["trace"]]
    size = _output_size(watched)
    progress_at = time.monotonic()
    while True:
        rc = sitl.poll()
        if rc is not None:
            if rc != 0:
                raise PairError("sitl", f"exited with code {rc}", sitl.stderr_tail())
            return
        rc = comp.poll()
        if rc is not None:
            raise PairError("companion", f"exited with code {rc} while the SITL was running",
                            comp.stderr_tail())
        now = time.monotonic()
        new_size = _output_size(watched)
        if new_size != size:
            size, progress_at = new_size, now
        elif now - progress_at > cfg.stall_s:
            last = _last_event(files["events"]) or {}
            if last.get("type") == "link" and last.get("state") == "lost":
                raise PairTimeout("sitl", f"hung: no telemetry for {now - progress_at:.0f} s "
                                  "(the companion reports the link lost)", sitl.stderr_tail())
            raise PairTimeout("companion", f"hung: no new events or trace rows for {now - progress_at:.0f} s",
                              comp.stderr_tail())
        if now > deadline:
            raise PairTimeout("sitl", f"still running after the {cfg.wall_budget_s(run.duration_s):.0f} s "
                              "wall-clock budget (--timeout)", sitl.stderr_tail())
        time.sleep(0.1)


# -- reading back ------------------------------------------------------------------------------
@dataclass
class PairData:
    """A run's records as arrays on the autopilot clock, model frames (NWU/FLU).

    ``truth_*`` come from FTC_SIM_TRUTH (the simulator), ``trace`` from the companion's CSV,
    ``u_cmd`` from the actuator outputs the autopilot reported (through the profile's PWM map and
    mixer: U as commanded, compensation included), ``comp_*`` from the FTC_COMPENSATION the
    companion sent.
    """

    events: list[dict[str, Any]]
    trace: dict[str, np.ndarray]
    truth_t_ms: np.ndarray
    truth_pos_m: np.ndarray  # (N, 3) NWU
    truth_vel_m_s: np.ndarray  # (N, 3) NWU
    truth_euler_rad: np.ndarray  # (N, 3) phi, theta, psi
    truth_u_fault: np.ndarray  # (N, 4)
    truth_rotor_offset: np.ndarray  # (N, n) rad²/s²
    truth_crashed: np.ndarray  # (N,) bool
    u_t_ms: np.ndarray
    u_cmd: np.ndarray  # (M, 4)
    rotor_cmd_omega_sq: np.ndarray  # (M, n)
    comp_t_ms: np.ndarray
    comp_u_offset: np.ndarray  # (K, 4)
    comp_strategy: np.ndarray  # (K,) MAVFTC_STRATEGY
    armed_at_end: bool | None
    last_pwm_us: tuple[float, ...]
    counts: dict[str, int]
    #: the vehicle profile the run flew (name or path, from pair.json)
    vehicle: str = "pelican"

    @property
    def parking_bound_n(self) -> float:
        """The flown airframe's tolerable sustained thrust fault, min(m g, T_max − m g): where
        Table 1's ±10 N AFTC bound is capped (docs/paper_errata.md §4.1)."""
        from companion.model.vehicle import load_profile

        return load_profile(self.vehicle).max_tolerable_thrust_fault_n

    def of_type(self, kind: str) -> list[dict[str, Any]]:
        return [e for e in self.events if e.get("type") == kind]

    @property
    def truth_t_s(self) -> np.ndarray:
        return self.truth_t_ms / 1000.0

    @property
    def trace_t_s(self) -> np.ndarray:
        return self.trace.get("t_boot_ms", np.zeros(0)) / 1000.0


_TRACE_TEXT = ("severity", "strategy", "parking_phase")


def read_events(path: Path) -> list[dict[str, Any]]:
    events: list[dict[str, Any]] = []
    if not path.exists():
        return events
    for line in path.read_text(errors="replace").splitlines():
        try:
            ev = json.loads(line)
        except json.JSONDecodeError:
            continue  # a killed companion may leave half a line
        if isinstance(ev, dict):
            events.append(ev)
    return events


def read_trace(path: Path) -> dict[str, np.ndarray]:
    if not path.exists():
        return {}
    cols: dict[str, list[Any]] = {}
    with open(path, newline="") as fh:
        reader = csv.DictReader(fh)
        names = list(reader.fieldnames or [])
        for name in names:
            cols[name] = []
        for row in reader:
            if any(v is None for v in row.values()):
                break  # truncated last row
            for name in names:
                v = row[name]
                if name in _TRACE_TEXT:
                    cols[name].append(v)
                else:
                    cols[name].append(float(v) if v not in ("", "nan") else np.nan)
    return {k: (np.array(v, dtype=object if k in _TRACE_TEXT else float)) for k, v in cols.items()}


_WANTED = ("FTC_SIM_TRUTH", "ACTUATOR_OUTPUT_STATUS", "FTC_COMPENSATION", "HEARTBEAT")


def iter_tlog(path: Path, wanted: tuple[str, ...]) -> Iterator[tuple[Any, bool]]:
    """(message, sent by the autopilot) for the ``wanted`` types in a tlog, in file order.

    A tlog is records of an 8-byte time stamp and one MAVLink packet. Only wanted packets are
    decoded (CRC-checked by pymavlink's ``decode``): a 300 s run holds ~250,000 messages and
    decoding all of them costs ~10 s. A record that does not frame cleanly (a file cut mid-packet
    by a killed companion, or MAVLink 1) ends the fast scan and pymavlink reads the rest.
    """
    import companion  # noqa: F401  (MAVLink 2 before pymavlink)
    from companion.mavlink.dialect import mavftc

    if not path.exists() or path.stat().st_size == 0:
        return
    ids = {getattr(mavftc, f"MAVLINK_MSG_ID_{w}") for w in wanted}
    mav = mavftc.MAVLink(None)
    buf = path.read_bytes()
    pos, size = 0, len(buf)
    while pos + 8 + 12 <= size:
        p = pos + 8
        if buf[p] != 0xFD:
            break
        length, incompat = buf[p + 1], buf[p + 2]
        total = 12 + length + (13 if incompat & 0x01 else 0)
        if p + total > size:
            break
        msg_id = buf[p + 7] | (buf[p + 8] << 8) | (buf[p + 9] << 16)
        if msg_id in ids:
            try:
                m = mav.decode(bytearray(buf[p:p + total]))
            except mavftc.MAVError:
                m = None
            if m is not None:
                yield m, m.get_srcComponent() == 1
        pos = p + total
    if pos + 8 < size:
        yield from _iter_tlog_slow(path, pos, set(wanted))


def _iter_tlog_slow(path: Path, offset: int, wanted: set[str]) -> Iterator[tuple[Any, bool]]:
    from companion.link import LinkConfig, open_connection

    conn = open_connection(str(path), LinkConfig())
    try:
        conn.f.seek(offset)
        while True:
            m = conn.recv_msg()
            if m is None:
                break
            if m.get_type() in wanted:
                yield m, m.get_srcComponent() == 1
    finally:
        conn.close()


def read_pair(out: Path, vehicle: str | None = None) -> PairData:
    """Read what a run left in ``out`` (complete or not).

    ``vehicle`` defaults to the profile the run flew (``pair.json``), so PWM is converted with the
    vehicle's own map; ``pelican`` only if the run left no pair.json.
    """
    from companion.model.vehicle import load_profile

    if vehicle is None:
        meta = out / "pair.json"
        vehicle = json.loads(meta.read_text()).get("vehicle", "pelican") if meta.exists() else "pelican"
    profile = load_profile(vehicle)
    mixer = profile.mixer()
    n = profile.n_rotors
    truth: list[tuple[float, ...]] = []
    u_rows: list[tuple[float, ...]] = []
    comp_rows: list[tuple[float, ...]] = []
    counts: dict[str, int] = {}
    armed: bool | None = None
    last_pwm: tuple[float, ...] = ()
    tlog = out / "companion.tlog"
    from companion.mavlink.dialect import mavftc

    for m, from_autopilot in iter_tlog(tlog, _WANTED):
        t = m.get_type()
        counts[t] = counts.get(t, 0) + 1
        if t == "FTC_SIM_TRUTH":
            p, v, a = m.position_ned, m.velocity_ned, m.attitude_rpy
            truth.append((m.time_boot_ms, *ned_to_nwu((p[0], p[1], p[2])), *ned_to_nwu((v[0], v[1], v[2])),
                          *euler_mavlink_to_model(a[0], a[1], a[2]),
                          *m.u_fault, *m.rotor_omega_sq_offset[:n], float(m.crashed)))
        elif t == "ACTUATOR_OUTPUT_STATUS" and from_autopilot:
            pwm = tuple(float(x) for x in m.actuator[:n])
            w2 = [profile.pwm_to_omega_sq(x) for x in pwm]
            u_rows.append((m.time_usec // 1000, *mixer.forward(w2), *w2))
            last_pwm = pwm
        elif t == "FTC_COMPENSATION" and not from_autopilot:
            comp_rows.append((m.time_boot_ms, m.strategy, *m.u_offset))
        elif t == "HEARTBEAT" and from_autopilot:
            armed = bool(m.base_mode & mavftc.MAV_MODE_FLAG_SAFETY_ARMED)
    tr = np.array(truth, dtype=float).reshape(-1, 15 + n) if truth else np.zeros((0, 15 + n))
    ur = np.array(u_rows, dtype=float) if u_rows else np.zeros((0, 5 + n))
    cr = np.array(comp_rows, dtype=float) if comp_rows else np.zeros((0, 6))
    # the tlog also holds duplicates a lossy link would show; keep one row per stamp, in order
    tr = _unique_by_time(tr)
    ur = _unique_by_time(ur)
    return PairData(
        events=read_events(out / "events.jsonl"), trace=read_trace(out / "trace.csv"),
        truth_t_ms=tr[:, 0].astype(np.int64), truth_pos_m=tr[:, 1:4], truth_vel_m_s=tr[:, 4:7],
        truth_euler_rad=tr[:, 7:10], truth_u_fault=tr[:, 10:14], truth_rotor_offset=tr[:, 14:14 + n],
        truth_crashed=tr[:, 14 + n] > 0.5, u_t_ms=ur[:, 0].astype(np.int64), u_cmd=ur[:, 1:5],
        rotor_cmd_omega_sq=ur[:, 5:5 + n], comp_t_ms=cr[:, 0].astype(np.int64), comp_u_offset=cr[:, 2:6],
        comp_strategy=cr[:, 1].astype(int), armed_at_end=armed, last_pwm_us=last_pwm, counts=counts,
        vehicle=vehicle)


def _unique_by_time(a: np.ndarray) -> np.ndarray:
    if len(a) == 0:
        return a
    _, idx = np.unique(a[:, 0], return_index=True)  # sorted by stamp, first copy of each
    return a[idx]


# -- summary and report ----------------------------------------------------------------------
def scenario_reference_m(scenario_path: Path, t_s: np.ndarray) -> np.ndarray:
    """The scenario's reference position (NWU) at each time (what the SITL tracks unless told otherwise)."""
    from sitl.scenario import load_scenario

    traj = load_scenario(scenario_path).trajectory.build()
    return np.array([traj.at(float(t)).pos_m for t in t_s]).reshape(-1, 3)


@dataclass
class PairSummary:
    """The scores of one pair run (see :mod:`tools.metrics`); ``None`` where it does not apply."""

    samples: int | None
    dropped: dict[str, int]
    fault_onset_s: float | None
    fault_end_s: float | None
    detection: Any  # metrics.DetectionScore | None
    thrust_estimate: Any  # metrics.EstimateScore | None
    rotor_estimate: Any  # metrics.EstimateScore | None (the true faulty rotor)
    faulty_rotor: int | None
    isolation: Any  # metrics.IsolationScore | None
    tracking: Any  # metrics.TrackingScore | None (until parking)
    tracking_fault: Any  # metrics.TrackingScore | None (during the fault window)
    severity: list[Any]
    strategy: list[Any]
    parking: Any  # metrics.ParkingTimeline | None
    crashed: bool
    armed_at_end: bool | None
    last_pwm_us: tuple[float, ...]
    notes: list[str] = field(default_factory=list)


def _try(notes: list[str], what: str, fn: Callable[[], Any]) -> Any:
    from tools.metrics import MetricsError

    try:
        return fn()
    except (MetricsError, IndexError, KeyError) as e:
        notes.append(f"{what}: not scored ({e})")
        return None


def summarize(data: PairData, scenario_path: Path, parking_bound_n: float | None = None,
              settle_s: float = 2.0) -> PairSummary:
    """Score a run. ``settle_s`` after the onset is left out of the estimate RMSE (issue 4's rule);
    ``parking_bound_n`` defaults to the flown airframe's (``PairData.parking_bound_n``)."""
    from tools import metrics as M

    if parking_bound_n is None:
        parking_bound_n = data.parking_bound_n

    notes: list[str] = []
    t = data.truth_t_s
    fault_any = np.any(np.abs(data.truth_u_fault) > 1e-6, axis=1)
    if data.truth_rotor_offset.size:
        fault_any |= np.any(np.abs(data.truth_rotor_offset) > 1e-6, axis=1)
    onset = float(t[fault_any][0]) if fault_any.any() else None
    end = float(t[fault_any][-1]) if fault_any.any() else None
    stop = next((e for e in reversed(data.events) if e.get("type") == "stop"), None)
    detection = M.detection_delay(M.event_times_s(data.events, "detection"), onset if onset is not None
                                  else float("inf"))
    hover = next(iter(M.event_times_s(data.events, "parking", phase="HOLD")), None)
    # Score the estimate while the fault lasts, leaving out the first settle_s (a quarter of a
    # short fault at most); not cut at parking: compensation, hence estimation, stays on.
    score_end = end if end is not None else 0.0
    if onset is not None and end is not None:
        settle_s = min(settle_s, 0.25 * (end - onset))

    thrust = rotor = iso = None
    faulty_rotor = None
    if onset is not None and len(data.trace.get("t_boot_ms", ())):
        tm, est, tru = M.common_samples(data.trace["t_boot_ms"], data.trace["f_hat_thrust"],
                                        data.truth_t_ms, data.truth_u_fault[:, 0])
        if np.any(np.abs(tru) > 1e-6):
            thrust = _try(notes, "thrust estimate", lambda: M.score_estimate(
                tm / 1000.0, est, tru, onset + settle_s, score_end + 1e-3))
        peak = np.max(np.abs(data.truth_rotor_offset), axis=0) if data.truth_rotor_offset.size else []
        if len(peak) and np.max(peak) > 1e-6:
            faulty_rotor = int(np.argmax(peak)) + 1
            col = f"f_hat_rotor{faulty_rotor}_omega_sq"
            tm, est, tru = M.common_samples(data.trace["t_boot_ms"], data.trace[col], data.truth_t_ms,
                                            data.truth_rotor_offset[:, faulty_rotor - 1])
            rotor = _try(notes, "rotor estimate", lambda: M.score_estimate(
                tm / 1000.0, est, tru, onset + settle_s, score_end + 1e-3))
            n = data.truth_rotor_offset.shape[1]
            cols = np.column_stack([data.trace[f"f_hat_rotor{i + 1}_omega_sq"] for i in range(n)])
            m = M.window_mask(data.trace_t_s, onset + 5.0, score_end + 1e-3)
            iso = M.isolation(data.events, cols[m], after_s=onset)
    ref = scenario_reference_m(scenario_path, t) if len(t) else np.zeros((0, 3))
    track_end = hover if hover is not None else np.inf
    tracking = _try(notes, "tracking", lambda: M.tracking_error(t, data.truth_pos_m, ref, -np.inf, track_end))
    tracking_fault = None
    if onset is not None and end is not None:
        tracking_fault = _try(notes, "tracking during the fault", lambda: M.tracking_error(
            t, data.truth_pos_m, ref, onset, min(end, track_end) + 1e-3))
    parking = None
    if data.of_type("parking") or any(e.get("level") == "PARKING" for e in data.of_type("severity")):
        parking = M.parking_timeline(data.events, t, data.truth_pos_m[:, 2], data.truth_vel_m_s[:, 2],
                                     data.truth_u_fault[:, 0], parking_bound_n, data.truth_crashed)
    crashed = bool(np.any(data.truth_crashed)) or any(
        str(e.get("text", "")).startswith("Crash") for e in data.of_type("statustext"))
    return PairSummary(
        samples=None if stop is None else int(stop.get("samples", 0)),
        dropped={} if stop is None else dict(stop.get("dropped", {})),
        fault_onset_s=onset, fault_end_s=end, detection=detection, thrust_estimate=thrust,
        rotor_estimate=rotor, faulty_rotor=faulty_rotor, isolation=iso, tracking=tracking,
        tracking_fault=tracking_fault, severity=M.severity_timeline(data.events),
        strategy=M.strategy_timeline(data.events), parking=parking, crashed=crashed,
        armed_at_end=data.armed_at_end, last_pwm_us=data.last_pwm_us, notes=notes)


def timeline_marks(s: PairSummary) -> list[tuple[float, str]]:
    """Times worth a vertical line on a plot: onset, detection, severity changes, parking phases."""
    marks: list[tuple[float, str]] = []
    if s.fault_onset_s is not None:
        marks.append((s.fault_onset_s, "fault"))
    if s.detection is not None and s.detection.first_s is not None:
        marks.append((s.detection.first_s, "detected"))
    p = s.parking
    if p is not None:
        for t, name in ((p.hover_s, "hover"), (p.land_s, "land"),
                        (None if p.touchdown is None else p.touchdown.t_s, "touchdown")):
            if t is not None:
                marks.append((t, name))
    return marks


def _f(x: float | None, fmt: str = ".2f", unit: str = "") -> str:
    if x is None or (isinstance(x, float) and not np.isfinite(x)):
        return "–"
    return f"{x:{fmt}}{unit}"


def summary_rows(s: PairSummary) -> list[tuple[str, str]]:
    """(metric, value) rows for a markdown table."""
    rows: list[tuple[str, str]] = []
    rows.append(("samples received / dropped", f"{s.samples if s.samples is not None else '–'} / "
                 f"{sum(s.dropped.values()) if s.dropped else 0}"))
    rows.append(("fault (true) onset – end",
                 f"{_f(s.fault_onset_s, '.2f', ' s')} – {_f(s.fault_end_s, '.2f', ' s')}"))
    d = s.detection
    if d is not None:
        rows.append(("first detection / delay",
                     f"{_f(d.first_s, '.2f', ' s')} / {_f(d.delay_s, '.2f', ' s')}"))
        rows.append(("detections before the onset", str(d.false_before_onset)))
    for name, e in (("f̂_T", s.thrust_estimate), (f"f̂ rotor {s.faulty_rotor}", s.rotor_estimate)):
        if e is not None:
            rows.append((f"{name} RMSE / lag / amplitude ratio ({e.t0_s:.0f}–{e.t1_s:.0f} s)",
                         f"{e.rmse:.4g} / {e.lag_s:.3f} s / {e.amplitude_ratio:.3f}"))
    if s.isolation is not None:
        i = s.isolation
        peaks = ", ".join(f"{p:.0f}" for p in i.peak_abs)
        rows.append(("isolated rotor(s) / first at",
                     f"{list(i.rotors) or 'none'} / {_f(i.first_s, '.2f', ' s')}"))
        rows.append(("peak |f̂| per rotor [rad²/s²]", peaks))
    if s.tracking is not None:
        tr = s.tracking
        rows.append(("tracking RMS / peak (until parking)",
                     f"{tr.rms_m:.3f} m / {tr.peak_m:.3f} m at {tr.peak_at_s:.1f} s"))
    if s.tracking_fault is not None:
        rows.append(("tracking RMS / peak during the fault", f"{s.tracking_fault.rms_m:.3f} m / "
                     f"{s.tracking_fault.peak_m:.3f} m"))
    rows.append(("severity timeline",
                 ", ".join(f"{x.value}@{x.t_s:.2f}s" for x in s.severity) or "NA throughout"))
    rows.append(("strategy timeline", ", ".join(f"{x.value}@{x.t_s:.2f}s" for x in s.strategy) or "none"))
    p = s.parking
    if p is not None:
        rows.append(("true fault passes the parking bound", _f(p.bound_exceeded_s, ".2f", " s")))
        rows.append(("PARKING / hover / land / disarm", " / ".join(
            _f(x, ".2f", " s") for x in (p.parking_s, p.hover_s, p.land_s, p.disarm_s))))
        rows.append(("touchdown / speed", "–" if p.touchdown is None else
                     f"{p.touchdown.t_s:.2f} s / {p.touchdown.speed_m_s:.2f} m/s"))
        rows.append(("mean landing speed", _f(p.landing_speed_m_s, ".2f", " m/s")))
    rows.append(("crash", "yes" if s.crashed else "no"))
    rows.append(("armed at the end / last motor PWM", f"{s.armed_at_end} / "
                 f"{', '.join(f'{x:.0f}' for x in s.last_pwm_us) or '–'}"))
    return rows


def md_cell(text: str) -> str:
    """A table cell: a bare | (as in |f̂|) would end the cell."""
    return text.replace("|", "\\|")


def markdown_table(rows: list[tuple[str, str]], head: tuple[str, str] = ("metric", "value")) -> str:
    lines = [f"| {head[0]} | {head[1]} |", "|---|---|"]
    lines += [f"| {md_cell(a)} | {md_cell(b)} |" for a, b in rows]
    return "\n".join(lines)


def write_pair_report(run: PairRun) -> Path:
    """``DIR/report.md`` (+ figures) for one pair run; for a failed run, the failure and what was kept."""
    from tools.figures import pair_figures

    cfg = run.config
    out = cfg.out
    lines = [f"# Pair run: {cfg.scenario} (strategy {cfg.strategy.value})", "",
             f"SITL (`python -m sitl serve --truth`) and companion (`python -m companion`) as two processes "
             f"over UDP on 127.0.0.1:{run.port}, speedup {cfg.speedup:g}, {run.duration_s:g} s of sim time "
             f"in {run.wall_s:.1f} s wall. Every time below is the autopilot's `time_boot_ms`.", ""]
    if run.error is not None:
        lines += ["## FAILED", "", "```", str(run.error), "```", "",
                  f"Exit codes: sitl {run.sitl_rc}, companion {run.companion_rc}. What was recorded up to "
                  "the failure is kept below and in the files.", ""]
    try:
        data = read_pair(out, cfg.vehicle)
        s = summarize(data, run.scenario_path)
    except (OSError, ValueError, IndexError) as e:
        lines += [f"Records could not be read: {e}", ""]
        data, s = None, None
    if data is not None and s is not None:
        lines += ["## Metrics", "", markdown_table(summary_rows(s)), ""]
        lines += [f"- {n}" for n in s.notes]
        ref = scenario_reference_m(run.scenario_path, data.truth_t_s)
        figs = pair_figures(out, data, ref, timeline_marks(s), cfg.scenario)
        if figs:
            lines += ["", "## Figures", ""] + [f"![{p.stem}]({p.name})" for p in figs]
    lines += ["", "## Files", ""] + [f"- `{k}`: `{Path(v).name}`" for k, v in run.files.items()]
    report = out / "report.md"
    report.write_text("\n".join(lines) + "\n")
    return report


# -- CLI ---------------------------------------------------------------------------------------
def _raise_interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.pair", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scenario", help="scenario TOML path or shipped name (sitl/scenarios/)")
    ap.add_argument("--out", required=True, type=Path, help="output directory (created)")
    ap.add_argument("--speedup", type=float, default=20.0, help="sim seconds per wall second (default 20)")
    ap.add_argument("--timeout", type=float, default=None,
                    help="wall-clock budget in s (default 3 × duration / speedup + 60)")
    ap.add_argument("--duration", type=float, default=None,
                    help="sim seconds to fly (default: the scenario's)")
    ap.add_argument("--strategy", choices=[s.value for s in Strategy], default="auto",
                    help="auto (severity decides), none (monitor only), pftc (PFTC controller throughout), "
                         "aftc (compensate any fault)")
    ap.add_argument("--vehicle", default="pelican", help="companion vehicle profile (default pelican)")
    ap.add_argument("--bounds", type=Path, default=None,
                    help="companion bounds file (default: the profile's)")
    args = ap.parse_args(argv)
    if args.speedup <= 0.0:
        ap.error("--speedup must be > 0 (the pair runs paced; 0 would outrun the companion)")
    cfg = PairConfig(scenario=args.scenario, out=args.out, speedup=args.speedup, timeout_s=args.timeout,
                     strategy=Strategy(args.strategy), vehicle=args.vehicle, duration_s=args.duration,
                     bounds=args.bounds)
    signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        run = run_pair(cfg)
    except PairConfigError as e:
        print(f"tools.pair: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"tools.pair: interrupted; both processes stopped; what was recorded is in {args.out}",
              file=sys.stderr)
        return 130
    report = write_pair_report(run)
    if run.error is not None:
        print(f"tools.pair: FAILED: {run.error}", file=sys.stderr)
        print(f"tools.pair: partial records and report: {report}", file=sys.stderr)
        return 1
    print(f"tools.pair: {cfg.scenario} ({cfg.strategy.value}) flown in {run.wall_s:.1f} s wall; "
          f"report: {report}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
