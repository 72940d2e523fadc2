"""``python -m sitl serve``: the simulated autopilot on MAVLink 2 links.

Owns: the ``serve`` subcommand's arguments, building the Simulator and the Endpoint from them,
signal handling (SIGINT/SIGTERM stop the loop cleanly) and the exit summary.
Must not touch: the loop, links or MAVLink semantics (:mod:`sitl.endpoint` and friends).

Usage::

    python -m sitl serve [--scenario FILE] [--vehicle PROFILE] --out CONN [--out CONN ...]
                         [--speedup X] [--sysid N] [--truth] [--duration S]
                         [--home-lat DEG --home-lon DEG --home-alt M] [--stats-json FILE]

Each ``--out`` is a pymavlink connection string: ``udpout:HOST:PORT`` (send to a listener),
``udpin:HOST:PORT`` (listen; replies go to whoever sent), ``tcp:HOST:PORT``, ``tcpin:HOST:PORT``.
Without ``--scenario`` the vehicle starts disarmed on the ground at home.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
from pathlib import Path
from typing import Any

from companion.config import ConfigError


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
    p.set_defaults(func=main_serve)
    return p


#: the name ``sitl/__main__.py`` looks for
add_parser = add_serve_parser


def build_scenario(args: argparse.Namespace) -> Any:
    from companion.vehicle import load_profile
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
    from sitl.commands import Home
    from sitl.endpoint import Endpoint, EndpointConfig, EndpointError, Link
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
    links: list[Link] = []
    try:
        for url in args.out:
            links.append(Link(url, args.sysid, args.compid))
        ep = Endpoint(Simulator(sc), links, EndpointConfig(sysid=args.sysid, compid=args.compid,
                                                            speedup=args.speedup, truth=args.truth,
                                                            home=home))
    except EndpointError as e:
        for link in links:
            link.conn.close()
        print(f"sitl serve: {e}", file=sys.stderr)
        return 2

    def _stop(signum: int, frame: Any) -> None:
        ep.stop()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    print(f"sitl serve: sysid {args.sysid}, {sc.vehicle.name}, scenario {sc.name!r}, "
          f"speedup {args.speedup:g}, links: {', '.join(args.out)}", flush=True)
    try:
        stats = ep.run(args.duration)
    finally:
        ep.close()
    summary = stats.summary()
    summary["errors_comm"] = ep.health().errors_comm
    summary["commands_executed"] = ep.commands.stats.executed
    summary["commands_duplicate"] = ep.commands.stats.duplicates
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
