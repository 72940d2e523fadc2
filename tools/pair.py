"""``python -m tools.pair``: one scenario flown by the SITL and the companion as two processes.

Owns: the command line and the order of a run: derive its inputs (:mod:`tools.pair_inputs`),
start ``python -m companion`` and then ``python -m sitl serve`` joined by MAVLink over UDP on
127.0.0.1 (an ephemeral port), watch and stop them (:mod:`tools.pair_processes`), and write the
report (:mod:`tools.pair_report`, reading the records with :mod:`tools.pair_records`; the
simulator's truth arrives as FTC_SIM_TRUTH inside the companion's tlog). It re-exports those
modules' public names, so ``tools.pair`` is the one import for a caller.
Must not touch: the simulator, the companion's logic, the metrics' math (:mod:`tools.metrics`)
or the drawing (:mod:`tools.figures`).

Usage::

    python -m tools.pair SCENARIO --out DIR [--speedup X] [--timeout S] [--duration S]
                         [--strategy auto|none|pftc|aftc] [--vehicle PROFILE] [--bounds FILE]
                         [--signing-key FILE] [--chaos SPEC]

``--signing-key FILE`` is passed to both processes (``sitl serve --signing-key`` and the
companion's): the link is MAVLink 2 signed both ways. A process that does not take the flag fails
the run naming it. ``--chaos SPEC`` puts :class:`tools.chaos.ChaosProxy` between the SITL's
``udpout`` and the companion's ``udpin``, both directions; the SPEC's durations are sim seconds
(its delays are divided by --speedup for the wall-clock proxy, its outages are placed on the SITL's
sim time, counted from the SITL's start as wall time × speedup); the proxy's counts go into
``pair.json`` (``chaos_stats``) and the report.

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
import json
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

from tools.chaos import ChaosError, ChaosProxy, ChaosSpec, ChaosSpecError
from tools.pair_inputs import (
    AFTC_FORCE_BOUND_N,
    DEFAULT_SPEEDUP,
    PairConfig,
    PairConfigError,
    Strategy,
    check_pair_flyable,
    derive_bounds,
    derive_scenario,
    scenario_duration_s,
)
from tools.pair_processes import (
    REPO,
    ChildProcess,
    PairError,
    PairRun,
    PairTimeout,
    free_udp_port,
    rejected_flag,
    tail_lines,
    wait_companion_started,
    watch_pair,
)
from tools.pair_records import PairData, iter_tlog, read_events, read_pair, read_trace
from tools.pair_report import (
    PairSummary,
    chaos_rows,
    markdown_table,
    md_cell,
    scenario_reference_m,
    summarize,
    summary_rows,
    timeline_marks,
    write_pair_report,
)

#: wall time the companion gets after the SITL's last frame to drain its socket
DRAIN_S = 0.5
#: flags the runner passes to both processes (a checkout whose process refuses one is named)
PASSED_THROUGH_FLAGS = ("--signing-key",)


# -- the run -----------------------------------------------------------------------------------
def wall_clock_spec(spec: ChaosSpec, speedup: float) -> ChaosSpec:
    """``spec`` (delays in sim seconds) as the proxy applies it: delays in wall seconds.

    The proxy delays on the wall clock; at ``--speedup X`` one wall second is X sim seconds, so a
    sim-time delay D is a wall delay D / X. Outages stay in sim seconds: the proxy's outage clock
    is the SITL's sim time (:func:`run_pair`)."""
    return replace(spec, delay_s=spec.delay_s / speedup, jitter_s=spec.jitter_s / speedup)


def parse_chaos(text: str | None) -> ChaosSpec | None:
    if text is None:
        return None
    try:
        return ChaosSpec.parse(text)
    except ChaosSpecError as e:
        raise PairConfigError(f"--chaos: {e}") from None


def check_signing_key(path: Path | None) -> None:
    """A PairConfigError naming the file (never the key) unless ``path`` holds a usable key."""
    if path is None:
        return
    from companion.mavlink.signing import KeyFileError, load_key

    try:
        load_key(path)
    except KeyFileError as e:
        raise PairConfigError(f"--signing-key: {e}") from None


def explain_rejected_flag(e: PairError) -> PairError:
    """A process that refused a flag this run passed to it (a checkout without signing): say which."""
    flag = rejected_flag(e.log_tail, PASSED_THROUGH_FLAGS)
    if flag is None:
        return e
    return PairError(e.process, f"{e.reason}: this checkout's {e.process} does not take {flag}", e.log_tail)


def start_proxy(run: PairRun, chaos: ChaosSpec, speedup: float) -> ChaosProxy:
    """The impairment proxy towards the companion's port (not started), its outages on sim time.

    Sim time 0 is the SITL's first datagram (its start-up, importing numpy and pymavlink, takes
    seconds of wall time that are no sim time); after it, sim time is wall time × speedup, which
    holds while the SITL keeps its pace (its lag resyncs are not seen here)."""
    applied = wall_clock_spec(chaos, speedup)
    run.chaos_spec = str(applied)
    first_forward_at: list[float] = []

    def sim_clock_s() -> float:
        now = time.monotonic()
        if not first_forward_at:
            if proxy.stats.forward.received == 0:
                return 0.0
            first_forward_at.append(now)
        return (now - first_forward_at[0]) * speedup

    try:
        proxy = ChaosProxy(applied, ("127.0.0.1", 0), ("127.0.0.1", run.port), outage_clock=sim_clock_s)
    except ChaosError as e:
        raise PairConfigError(f"--chaos: {e}") from None
    return proxy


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
    chaos = parse_chaos(cfg.chaos)
    check_signing_key(cfg.signing_key)
    run = PairRun(cfg, scenario_path, duration_s)
    files = {"events": out / "events.jsonl", "trace": out / "trace.csv", "tlog": out / "companion.tlog"}
    for p in files.values():
        p.unlink(missing_ok=True)  # stale files from an earlier run would read as this run's
    run.files = dict(files)
    run.port = free_udp_port()
    signing = [] if cfg.signing_key is None else ["--signing-key", str(cfg.signing_key)]
    comp_cmd = [sys.executable, "-m", "companion", "--master", f"udpin:127.0.0.1:{run.port}",
                "--vehicle", cfg.vehicle, "--events", str(files["events"]), "--trace", str(files["trace"]),
                "--tlog", str(files["tlog"]), *signing]
    if bounds is not None:
        comp_cmd += ["--bounds", str(bounds)]
    if cfg.strategy in (Strategy.NONE, Strategy.PFTC):
        comp_cmd += ["--adapter", "none"]
    comp_cmd += list(cfg.companion_args)
    wall0 = time.monotonic()
    proxy: ChaosProxy | None = None
    sitl_port = run.port
    if chaos is not None:
        proxy = start_proxy(run, chaos, cfg.speedup)
        sitl_port = proxy.listen_address[1]
    # Both processes fly the same profile: the SITL's scenario vehicle is overridden by --vehicle.
    sitl_cmd = [sys.executable, "-m", "sitl", "serve", "--scenario", str(scenario_path),
                "--vehicle", cfg.vehicle,
                "--out", f"udpout:127.0.0.1:{sitl_port}", "--speedup", f"{cfg.speedup:g}", "--truth",
                "--duration", f"{duration_s:g}", *signing, *cfg.sitl_args]
    comp: ChildProcess | None = None
    sitl: ChildProcess | None = None
    try:
        comp = ChildProcess("companion", comp_cmd, out)
        run.files.update(companion_stdout=comp.stdout_path, companion_stderr=comp.stderr_path)
        wait_companion_started(comp, files["events"])
        if proxy is not None:
            proxy.start()
        sitl = ChildProcess("sitl", sitl_cmd, out)
        run.files.update(sitl_stdout=sitl.stdout_path, sitl_stderr=sitl.stderr_path)
        if on_started is not None:
            on_started({"companion": comp.pid, "sitl": sitl.pid})
        budget_s = cfg.wall_budget_s(duration_s)
        watch_pair(comp, sitl, files["events"], files["trace"], cfg.stall_s, wall0 + budget_s, budget_s)
        time.sleep(DRAIN_S)
        if comp.poll() is not None:
            raise PairError("companion", f"exited with code {comp.poll()} before the SITL finished",
                            comp.stderr_tail())
    except PairError as e:
        run.error = explain_rejected_flag(e)
    finally:
        if sitl is not None:
            run.sitl_rc = sitl.stop()
        if proxy is not None:
            run.chaos_stats = proxy.stop().as_dict()
            if proxy.error is not None and run.error is None:
                run.error = PairError("chaos proxy", f"failed: {proxy.error!r}")
        if comp is not None:
            run.companion_rc = comp.stop()
        run.wall_s = time.monotonic() - wall0
        (out / "pair.json").write_text(json.dumps(run.to_json(), indent=2))
    if run.error is None and run.companion_rc not in (0, None):
        run.error = PairError("companion", f"exited with code {run.companion_rc} when stopped",
                              tail_lines(out / "companion.stderr.log"))
        (out / "pair.json").write_text(json.dumps(run.to_json(), indent=2))
    return run


# -- CLI ---------------------------------------------------------------------------------------
def _raise_interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.pair", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scenario", help="scenario TOML path or shipped name (sitl/scenarios/)")
    ap.add_argument("--out", required=True, type=Path, help="output directory (created)")
    ap.add_argument("--speedup", type=float, default=DEFAULT_SPEEDUP,
                    help=f"sim seconds per wall second (default {DEFAULT_SPEEDUP:g})")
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
    ap.add_argument("--signing-key", type=Path, default=None, metavar="FILE",
                    help="MAVLink 2 signing key file (a passphrase or 64 hex digits), passed to both "
                         "processes")
    ap.add_argument("--chaos", default=None, metavar="SPEC",
                    help="impair the link both ways through tools.chaos's proxy, e.g. "
                         "loss=0.1,delay=20ms,jitter=50ms,dup=0.02,outage=120s+3s,seed=1 "
                         "(durations in sim seconds)")
    args = ap.parse_args(argv)
    if args.speedup <= 0.0:
        ap.error("--speedup must be > 0 (the pair runs paced; 0 would outrun the companion)")
    cfg = PairConfig(scenario=args.scenario, out=args.out, speedup=args.speedup, timeout_s=args.timeout,
                     strategy=Strategy(args.strategy), vehicle=args.vehicle, duration_s=args.duration,
                     bounds=args.bounds, signing_key=args.signing_key, chaos=args.chaos)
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
    if run.chaos_stats is not None:
        print(markdown_table(chaos_rows(run.chaos_stats), ("link (chaos proxy)", "sitl → companion / back")))
    return 0


__all__ = [
    "AFTC_FORCE_BOUND_N", "DEFAULT_SPEEDUP", "REPO", "ChildProcess", "PairConfig", "PairConfigError",
    "PairData", "PairError",
    "PairRun", "PairSummary", "PairTimeout", "Strategy", "chaos_rows", "check_pair_flyable", "derive_bounds",
    "derive_scenario", "free_udp_port", "iter_tlog", "main", "markdown_table", "md_cell", "read_events",
    "read_pair", "read_trace", "run_pair", "scenario_duration_s", "scenario_reference_m", "summarize",
    "summary_rows", "tail_lines", "timeline_marks", "write_pair_report",
]


if __name__ == "__main__":
    raise SystemExit(main())
