"""``python -m tools.router``: an in-process zenoh router for a fleet's telemetry plane.

Owns: opening one zenoh session in ``router`` mode (no zenohd binary needed), printing the
endpoints it listens on, and staying up until SIGINT/SIGTERM or ``--duration``.
Must not touch: vehicle links, the FTC loop, ``sitl`` internals. Companions, SITLs and
monitors reach it with ``--zenoh-connect tcp/HOST:PORT`` / ``--connect tcp/HOST:PORT``.

The first line on stdout is ``listening <endpoint> [<endpoint> ...]`` once the router is up
(with any port 0 resolved), so that scripts and tests can start it on a free port.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
from collections.abc import Sequence
from types import FrameType
from typing import Any

from companion.telemetry.publish import (
    DEFAULT_ROUTER_ENDPOINT,
    TelemetryConfigError,
    TelemetryUnavailable,
    ZenohOptions,
    open_session,
)

log = logging.getLogger("tools.router")

#: what an in-process router for one machine's fleet listens on: loopback, a free port
LOOPBACK_FREE_PORT = "tcp/127.0.0.1:0"


def open_router(listen: Sequence[str] = (LOOPBACK_FREE_PORT,), connect: Sequence[str] = (),
                config_file: str | None = None,
                multicast_scouting: bool = False) -> tuple[Any, tuple[str, ...]]:
    """A zenoh session in router mode and the endpoints it listens on (port 0 resolved).

    Raises :class:`TelemetryUnavailable` / :class:`TelemetryConfigError`; the caller closes it.
    """
    options = ZenohOptions(mode="router", listen=tuple(listen) or None, connect=tuple(connect) or None,
                           config_file=config_file, multicast_scouting=multicast_scouting)
    return open_session(options, default_mode="router", default_listen=(DEFAULT_ROUTER_ENDPOINT,))


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m tools.router", description=__doc__.split("\n")[0])
    p.add_argument(
        "--listen",
        action="append",
        metavar="ENDPOINT",
        help=f"endpoint to listen on, repeatable (default {DEFAULT_ROUTER_ENDPOINT}; port 0 = a free port)",
    )
    p.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help="another router to connect to (a multi-site fleet), repeatable",
    )
    p.add_argument("--config", metavar="FILE", help="zenoh JSON5 config file (mode is forced to router)")
    p.add_argument(
        "--multicast-scouting", action="store_true", help="answer multicast scouting (off by default)"
    )
    p.add_argument(
        "--duration", type=float, metavar="S", help="exit after S seconds (default: run until signalled)"
    )
    return p


def main(argv: Sequence[str] | None = None) -> int:
    ns = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        session, locators = open_router(ns.listen or (), ns.connect or (), ns.config, ns.multicast_scouting)
    except (TelemetryUnavailable, TelemetryConfigError) as exc:
        print(f"tools.router: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    print("listening " + " ".join(locators or ("(from config)",)), flush=True)
    log.info("zenoh router %s up; Ctrl-C to stop", session.zid())
    try:
        stop.wait(ns.duration)
    finally:
        session.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
