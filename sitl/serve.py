"""``python -m sitl serve``: the simulated autopilot on MAVLink 2 links.

Owns: the ``serve`` subcommand's arguments, building the Simulator and the Endpoint from them,
signal handling (SIGINT/SIGTERM stop the loop cleanly), the exit summary, and the optional zenoh
truth publisher (:class:`TruthPublisher`, ``sim/<name>/truth``) hooked into the endpoint loop.
Must not touch: the loop, links or MAVLink semantics (:mod:`sitl.endpoint` and friends); the
key space and payloads (``companion.telemetry.schema``); zenoh sessions (``companion.telemetry.publish``).

Usage::

    python -m sitl serve [--scenario FILE] [--vehicle PROFILE] --out CONN [--out CONN ...]
                         [--speedup X] [--sysid N] [--truth] [--duration S] [--lockstep-companion MS]
                         [--home-lat DEG --home-lon DEG --home-alt M] [--stats-json FILE]
                         [--name NAME] [--zenoh-truth] [--zenoh-connect EP] [--zenoh-listen EP] ...

Zenoh truth is off unless asked for: ``--zenoh-truth`` or any other ``--zenoh-*`` flag turns it
on (``--no-zenoh`` wins over all of them), so a plain ``serve`` opens no zenoh session. The
vehicle's key chunk is ``--name``, default ``v<sysid>`` — the companion's default for the same
system id, so the monitor shows the truth and the estimates of one pair in one row.

Each ``--out`` is a pymavlink connection string: ``udpout:HOST:PORT`` (send to a listener),
``udpin:HOST:PORT`` (listen; replies go to whoever sent), ``tcp:HOST:PORT``, ``tcpin:HOST:PORT``.
A trailing ``,secure`` marks that link secure: SETUP_SIGNING is obeyed there only (as ArduPilot
obeys it on USB only). Without ``--scenario`` the vehicle starts disarmed on the ground at home.

``--signing-key FILE``: MAVLink 2 signing on every link (UDP only): FILE holds a passphrase (the key
is its SHA-256, as MAVProxy's ``signing setup`` and QGroundControl derive it) or 64 hex digits.
Link ids are 0, 1, ... in ``--out`` order. Everything sent is signed; what is received unsigned,
badly signed or replayed is dropped and counted (``signing_*`` in the exit summary), RADIO_STATUS
excepted. ``--signing-state FILE`` keeps the signing timestamp from going backwards across a
restart. A bad key file is exit 2 naming the file; the key is never printed.
"""

from __future__ import annotations

import argparse
import gc
import json
import logging
import signal
import sys
import time
from pathlib import Path
from typing import Any

from companion.model.config import ConfigError
from companion.model.frames import wrap_pi
from sitl.units import US_PER_MS, US_PER_S

#: ``--zenoh-*`` destinations whose presence on the command line turns truth publishing on
_ZENOH_DESTS = ("zenoh_truth", "zenoh_connect", "zenoh_listen", "zenoh_config", "zenoh_mode",
                "zenoh_multicast_scouting", "zenoh_gossip", "zenoh_truth_period_ms")


class TruthPublisher:
    """The endpoint's per-frame hook that publishes the simulator's truth on ``sim/<name>/truth``.

    Called at control periods with that frame's stamp [µs sim time] (the endpoint leaves out the
    periods before :attr:`next_due_us`); publishes at most one
    sample per ``period_ms`` of **sim** time, on the period grid (stamps that are multiples of the
    period when the control rate divides it), and reads ``sim.truth()`` / ``sim.state_vector``
    only for the samples it publishes. Values are the model frame the schema names (world NWU,
    body FLU), not MAVLink's NED. The put is zenoh's (``CongestionControl.DROP``; never raises), so
    this never blocks the loop. ``cost_s`` / ``cpu_s`` are the wall / loop-thread CPU time spent
    in here (for the exit summary).
    """

    def __init__(self, sim: Any, telemetry: Any, period_ms: int) -> None:
        self.sim = sim
        self.telemetry = telemetry
        self.period_us = max(0, int(period_ms)) * US_PER_MS
        self._next_us = 0
        self.calls = 0
        self.published = 0
        self.cost_s = 0.0
        self.cpu_s = 0.0

    @property
    def next_due_us(self) -> int:
        """The stamp of the next frame this publishes at: the endpoint calls it from there on and
        leaves out the frames before (a call for one of those would do nothing)."""
        return self._next_us

    def __call__(self, stamp_us: int) -> None:
        t0 = time.perf_counter()
        c0 = time.thread_time()
        self.calls += 1
        if stamp_us >= self._next_us or stamp_us + self.period_us < self._next_us:
            p = self.period_us
            self._next_us = stamp_us - stamp_us % p + p if p else stamp_us + 1
            sim = self.sim
            tr = sim.truth()
            # sim.state's position, attitude (yaw wrapped) and velocity, without its record
            s = sim.state_vector
            if self.telemetry.publish_truth(stamp_us // US_PER_MS, tr.u_offset, tr.rotor_omega_sq_offset,
                                            tr.rotor_effectiveness, s[0:3], (s[6], s[7], wrap_pi(s[8])),
                                            s[3:6]):
                self.published += 1
        self.cpu_s += time.thread_time() - c0
        self.cost_s += time.perf_counter() - t0

    def summary(self) -> dict[str, float]:
        """Published count; wall and loop-thread CPU time per control period and per sample [µs]."""
        calls, n = max(self.calls, 1), max(self.published, 1)
        return {
            "zenoh_truth_published": self.published,
            "zenoh_truth_us_per_frame": US_PER_S * self.cost_s / calls,
            "zenoh_truth_us_per_sample": US_PER_S * self.cost_s / n,
            "zenoh_truth_cpu_us_per_sample": US_PER_S * self.cpu_s / n,
        }


def zenoh_requested(args: argparse.Namespace) -> bool:
    """Whether the command line asks for zenoh truth (any ``--zenoh-*`` flag, and no ``--no-zenoh``)."""
    if getattr(args, "no_zenoh", False):
        return False
    return any(getattr(args, d, None) not in (None, False) for d in _ZENOH_DESTS)


def vehicle_name(args: argparse.Namespace) -> str:
    """The key chunk of this vehicle: ``--name`` or ``v<sysid>`` (the companion's default too)."""
    return str(args.name) if args.name is not None else f"v{args.sysid}"


def add_serve_parser(subparsers: Any) -> argparse.ArgumentParser:
    p = subparsers.add_parser("serve", help="run the simulated autopilot on MAVLink 2 links (UDP/TCP)",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default=None,
                   help="scenario TOML path or shipped name (default: on the ground, disarmed)")
    p.add_argument("--vehicle", default=None, help="vehicle profile name or TOML (default: pelican, "
                   "or the scenario's)")
    p.add_argument("--out", action="append", required=True, metavar="CONN",
                   help="pymavlink connection string; repeat for several links")
    p.add_argument("--speedup", type=float, default=1.0,
                   help="sim seconds per wall second (1 = real time, 0 = as fast as possible)")
    p.add_argument("--sysid", type=int, default=1, help="MAVLink system id (default 1)")
    p.add_argument("--compid", type=int, default=1, help="MAVLink component id (default 1)")
    p.add_argument("--truth", action="store_true", help="also send FTC_SIM_TRUTH (simulator truth)")
    p.add_argument("--duration", type=float, default=None,
                   help="stop after this many sim seconds (default: run until SIGINT/SIGTERM)")
    p.add_argument("--home-lat", type=float, default=None, help="home latitude [deg]")
    p.add_argument("--home-lon", type=float, default=None, help="home longitude [deg]")
    p.add_argument("--home-alt", type=float, default=None, help="home altitude AMSL [m]")
    p.add_argument("--seed", type=int, default=None, help="override the scenario's seed")
    p.add_argument("--stats-json", default=None, help="write the loop statistics here at exit")
    p.add_argument("--signing-key", default=None, metavar="FILE",
                   help="sign every packet and accept only signed ones (FILE: passphrase or 64 hex digits)")
    p.add_argument("--signing-state", default=None, metavar="FILE",
                   help="the signing timestamp's bound, kept across restarts (with --signing-key)")
    p.add_argument("--lockstep-companion", type=int, default=None, metavar="MS",
                   help="run at most MS of sim time ahead of the newest autopilot time the companion "
                   "has shown it processed (FTC_STATUS / FTC_COMPENSATION time_boot_ms): results "
                   "independent of the machine's speed (docs/sitl_mavlink.md, Lockstep)")
    p.add_argument("--name", default=None, metavar="NAME",
                   help="vehicle name in the zenoh key space sim/NAME/truth (default v<sysid>, "
                   "as the companion's)")
    from companion.telemetry.publish import add_zenoh_arguments

    g = add_zenoh_arguments(p, publisher=False)
    g.add_argument("--zenoh-truth", action="store_true",
                   help="publish sim/NAME/truth (implied by any other --zenoh-* flag; default: "
                   "a peer on a free loopback port)")
    g.add_argument("--zenoh-truth-period-ms", type=int, default=None, metavar="MS",
                   help="at most one truth sample per MS of sim time; 0 = every control period "
                   "(default 20)")
    p.set_defaults(func=main_serve)
    return p


#: the name ``sitl/__main__.py`` looks for
add_parser = add_serve_parser


def build_scenario(args: argparse.Namespace) -> Any:
    from companion.model.vehicle import load_profile
    from sitl.scenario import InitialState, Scenario, load_scenario

    if args.scenario is not None:
        sc = load_scenario(args.scenario)
        if args.vehicle is not None:
            sc = sc.replace(vehicle=load_profile(args.vehicle))
    else:
        sc = Scenario(vehicle=load_profile(args.vehicle or "pelican"), name="serve",
                      description="on the ground at home, disarmed",
                      initial=InitialState(pos_m=(0.0, 0.0, 0.0), armed=False, hover_rotors=False))
    if args.seed is not None:
        sc = sc.replace(seed=args.seed)
    return sc


def main_serve(args: argparse.Namespace) -> int:
    from companion.mavlink.signing import KeyFileError, SigningError, TimestampFile, load_key
    from sitl.commands import Home
    from sitl.endpoint import Endpoint, EndpointConfig
    from sitl.links import EndpointError, Link, LinkSigning, split_secure
    from sitl.sim import Simulator

    try:
        sc = build_scenario(args)
    except ConfigError as e:
        print(f"sitl serve: bad scenario/vehicle: {e}", file=sys.stderr)
        return 2
    d = Home()
    home = Home(d.lat_deg if args.home_lat is None else args.home_lat,
                d.lon_deg if args.home_lon is None else args.home_lon,
                d.alt_m if args.home_alt is None else args.home_alt)
    if not (-90.0 <= home.lat_deg <= 90.0 and -180.0 <= home.lon_deg <= 180.0):
        print("sitl serve: home latitude/longitude out of range", file=sys.stderr)
        return 2
    truth_pub: TruthPublisher | None = None
    tel: Any = None
    if zenoh_requested(args):
        from companion.telemetry.publish import TelemetryConfigError, open_telemetry, options_from_args
        from companion.telemetry.schema import InvalidVehicleName, key

        try:
            options = options_from_args(args)
            name = vehicle_name(args)
            truth_key = key(name, "truth")
        except (TelemetryConfigError, InvalidVehicleName) as e:
            print(f"sitl serve: {e}", file=sys.stderr)
            return 2
        # A zenoh problem is one warning and a null publisher: the autopilot serves on without it.
        logging.basicConfig(level=logging.WARNING, format="sitl serve: %(message)s")
        tel = open_telemetry(name, options)
        if tel.enabled:
            print(f"sitl serve: zenoh truth on {truth_key} every {options.truth_period_ms} ms sim time, "
                  f"listening on {' '.join(tel.locators) or '(nothing)'}", flush=True)
    signing_key: bytes | None = None
    store: TimestampFile | None = None
    if args.signing_key is not None:
        try:
            signing_key = load_key(args.signing_key)
        except KeyFileError as e:
            print(f"sitl serve: --signing-key: {e}", file=sys.stderr)
            return 2
        if args.signing_state is not None:
            store = TimestampFile(args.signing_state)
    links: list[Link] = []
    try:
        for link_id, out in enumerate(args.out):
            url, secure = split_secure(out)
            signing = (LinkSigning.with_key(signing_key, link_id, secure, store)
                       if signing_key is not None else None)
            links.append(Link(url, args.sysid, args.compid, secure=secure, signing=signing))
        sim = Simulator(sc)
        if tel is not None and tel.enabled:
            truth_pub = TruthPublisher(sim, tel, options.truth_period_ms)
        ep = Endpoint(sim, links, EndpointConfig(sysid=args.sysid, compid=args.compid,
                                                 speedup=args.speedup, truth=args.truth, home=home,
                                                 lockstep_companion_ms=args.lockstep_companion),
                      on_frame=truth_pub)
    except (EndpointError, SigningError) as e:
        for link in links:
            link.conn.close()
        if tel is not None:
            tel.close()
        print(f"sitl serve: {e}", file=sys.stderr)
        return 2

    def _stop(signum: int, frame: Any) -> None:
        ep.stop()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    print(f"sitl serve: sysid {args.sysid}, {sc.vehicle.name}, scenario {sc.name!r}, "
          f"speedup {args.speedup:g}, links: {', '.join(args.out)}"
          f"{', signed' if signing_key is not None else ''}", flush=True)
    # what start-up made (modules, kernels, the dialect) lives as long as the process: out of the
    # collector's way, so a collection in the loop looks only at what the loop made
    gc.freeze()
    try:
        stats = ep.run(args.duration)
    finally:
        ep.close()
        if tel is not None:
            tel.close()
    summary = stats.summary()
    if truth_pub is not None:
        summary.update(truth_pub.summary())
    summary["errors_comm"] = ep.health().errors_comm
    # the control periods the paced loop ran as planned frame-only wakes (Endpoint._fast_period)
    summary["frame_only_periods"] = ep.fast_periods
    summary["commands_executed"] = ep.commands.stats.executed
    summary["commands_duplicate"] = ep.commands.stats.duplicates
    summary.update(ep.link_summary())
    summary.update(ep.lockstep.summary())
    line = ", ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}" for k, v in summary.items())
    print(f"sitl serve: done: {line}", flush=True)
    if args.stats_json:
        Path(args.stats_json).write_text(json.dumps(summary, indent=2))
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sitl.serve")
    sub = parser.add_subparsers(dest="command", required=True)
    add_serve_parser(sub)
    args = parser.parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    raise SystemExit(main())
