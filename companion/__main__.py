"""``python -m companion``: the companion's command line.

Owns: argument parsing and validation (a bad argument is a clear message naming it, exit code
2), signal handling (SIGINT/SIGTERM stop cleanly, files flushed and closed), and the process
exit code. Must not touch: MAVLink, observers, decisions (that is :mod:`companion.app`).

Exit codes: 0 finished (tlog end, --duration, signal); 1 the link failed at run time, or was
lost with ``--on-link-lost exit``; 2 bad arguments (including a connection string that cannot
be opened, and a signing key file that is missing, unreadable or empty: the message names the
file, never the key).
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
from pathlib import Path
from types import FrameType

#: BLAS threads for this process, unless the user set their own. The companion's linear algebra
#: is 9 × 9 at most (the observers' discretisation, once per new sample interval); OpenBLAS's
#: default of a thread per core turns each such ``expm`` from ~0.02 ms into 2–8 ms on a busy
#: 2-core machine (its threads wake for every call). Set before numpy loads (the imports below).
BLAS_THREADS = "1"
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_var, BLAS_THREADS)

from companion.model.config import ConfigError  # noqa: E402 (after the BLAS threads are set)
from companion.model.vehicle import VehicleProfile, list_profiles, load_profile  # noqa: E402
from companion.telemetry.publish import (  # noqa: E402
    TelemetryConfigError,
    add_zenoh_arguments,
    options_from_args,
)
from companion.telemetry.schema import InvalidVehicleName, check_vehicle  # noqa: E402

EXIT_OK = 0
EXIT_RUNTIME = 1
EXIT_USAGE = 2
#: MAVLink system ids are uint8; 0 means "broadcast", not a sender
MAX_SYSTEM_ID = 255


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m companion",
        description="Detect, estimate and rate rotor faults from a MAVLink link; command compensation "
                    "or fault parking. See docs/companion.md.",
    )
    p.add_argument("--master", required=True, metavar="CONN",
                   help="pymavlink connection string (udpin:0.0.0.0:14550, udpout:HOST:PORT, "
                        "tcp:HOST:PORT, /dev/ttyUSB0,57600) or a .tlog file (replayed as fast as it can "
                        "be read, never sent to)")
    p.add_argument("--vehicle", required=True, metavar="PROFILE",
                   help=f"shipped profile name ({', '.join(list_profiles())}) or a profile TOML path")
    p.add_argument("--bounds", type=Path, metavar="FILE",
                   help="severity bounds TOML (default: the profile's)")
    p.add_argument("--events", type=Path, metavar="FILE.jsonl", help="write events as JSON Lines")
    p.add_argument("--trace", type=Path, metavar="FILE.csv", help="write a per-sample CSV trace")
    p.add_argument("--tlog", type=Path, metavar="FILE",
                   help="write a MAVLink tlog of everything received and sent")
    p.add_argument("--dry-run", action="store_true",
                   help="decide and log, but send nothing (no heartbeat, no stream requests, no commands)")
    p.add_argument("--sysid", type=int, default=1, metavar="N",
                   help="the companion's MAVLink system id (default 1: the vehicle's, as MAVLink recommends)")
    p.add_argument("--adapter", choices=("auto", "sitl", "none"), default="auto",
                   help="how to command the autopilot: by the plugin that recognises it (auto: its "
                        "HEARTBEAT, "
                        "else its AUTOPILOT_VERSION), the project's SITL, or none (monitor only)")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds (link clock)")
    p.add_argument("--status-rate", type=float, default=5.0, metavar="HZ", help="FTC_STATUS rate (default 5)")
    p.add_argument("--stream-rate", type=float, default=100.0, metavar="HZ",
                   help="telemetry rate to request when a stream arrives slower (default 100)")
    p.add_argument("--calibrate-thrust", action="store_true",
                   help="calibrate the thrust scale from the first steady hover (observers frozen from "
                        "lift-off until then; see docs/real_autopilots.md). Default off")
    p.add_argument("--calibration-timeout", type=float, default=30.0, metavar="S",
                   help="with --calibrate-thrust: give up (profile scale) after S s of flight (default 30)")
    p.add_argument("--signing-key", type=Path, metavar="FILE",
                   help="MAVLink 2 signing: FILE holds a passphrase (the key is its SHA-256, as MAVProxy "
                        "and QGroundControl derive it) or 64 hex digits. Everything sent is signed; only "
                        "verified packets are used (RADIO_STATUS excepted). See docs/signing.md")
    p.add_argument("--bind-source", action="store_true",
                   help="without signing: after the autopilot's first HEARTBEAT, take frames with its ids "
                        "only from that UDP source address (the others are counted and dropped)")
    p.add_argument("--reorder-window-ms", type=int, default=None, metavar="MS",
                   help="put telemetry arriving out of order by up to MS ms (autopilot time) back in "
                        "order; the buffer opens at the first out-of-order message (default 80; 0: off)")
    p.add_argument("--on-link-lost", choices=("wait", "exit"), default="wait",
                   help="when the autopilot goes silent: keep waiting for it (default; observers frozen, "
                        "nothing commanded) or stop with exit code 1, files complete")
    p.add_argument("--name", metavar="NAME",
                   help="vehicle name in the zenoh key space mavftc/NAME/... (default v<sysid>)")
    add_zenoh_arguments(p)
    return p


def _check_output(parser: argparse.ArgumentParser, name: str, path: Path | None) -> None:
    if path is None:
        return
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        parser.error(f"{name} {path}: directory {parent} does not exist")
    if path.is_dir():
        parser.error(f"{name} {path}: is a directory")


def parse_args(argv: list[str] | None = None) -> tuple[argparse.Namespace, VehicleProfile]:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        profile = load_profile(args.vehicle)
    except ConfigError as exc:
        parser.error(f"--vehicle {args.vehicle}: {exc}")
    if args.bounds is not None and not args.bounds.is_file():
        parser.error(f"--bounds {args.bounds}: no such file")
    if not 1 <= args.sysid <= MAX_SYSTEM_ID:
        parser.error(f"--sysid {args.sysid}: must be 1..255")
    if args.duration is not None and not args.duration > 0:
        parser.error(f"--duration {args.duration}: must be > 0")
    if not args.status_rate >= 0:
        parser.error(f"--status-rate {args.status_rate}: must be >= 0")
    if not args.stream_rate > 0:
        parser.error(f"--stream-rate {args.stream_rate}: must be > 0")
    if not args.calibration_timeout > 0:
        parser.error(f"--calibration-timeout {args.calibration_timeout}: must be > 0")
    for name in ("events", "trace", "tlog"):
        _check_output(parser, f"--{name}", getattr(args, name))
    master = args.master
    if master.lower().endswith(".tlog") and ":" not in master and not Path(master).is_file():
        parser.error(f"--master {master}: no such tlog file")
    if args.tlog is not None and Path(master).resolve() == args.tlog.resolve():
        parser.error("--tlog: must not be the --master file being replayed")
    if args.reorder_window_ms is not None and args.reorder_window_ms < 0:
        parser.error(f"--reorder-window-ms {args.reorder_window_ms}: must be >= 0")
    args.key = None
    if args.signing_key is not None:
        from companion.mavlink.signing import KeyFileError, load_key
        try:
            args.key = load_key(args.signing_key)
        except KeyFileError as exc:
            parser.error(f"--signing-key: {exc}")  # names the file and the reason only
    if args.name is None:
        args.name = f"v{args.sysid}"
    try:
        check_vehicle(args.name)
        args.zenoh = options_from_args(args)
    except (TelemetryConfigError, InvalidVehicleName) as exc:
        parser.error(f"zenoh: {exc}")
    return args, profile


def main(argv: list[str] | None = None) -> int:
    args, profile = parse_args(argv)
    # Imported after argument checks so `--help` and usage errors stay fast (pymavlink ~0.3 s).
    from companion.app import LINK_LOST_REASON, AppConfig, Companion
    from companion.link import LinkError

    cfg = AppConfig(master=args.master, vehicle=args.vehicle, bounds=args.bounds, events=args.events,
                    trace=args.trace, tlog=args.tlog, dry_run=args.dry_run, sysid=args.sysid,
                    adapter=args.adapter, status_rate_hz=args.status_rate, duration_s=args.duration,
                    stream_rate_hz=args.stream_rate, zenoh=args.zenoh, name=args.name,
                    calibrate_thrust=args.calibrate_thrust,
                    calibration_timeout_s=args.calibration_timeout, signing_key=args.key,
                    bind_source=args.bind_source, reorder_window_ms=args.reorder_window_ms,
                    on_link_lost=args.on_link_lost)
    try:
        app = Companion(cfg, profile)
    except LinkError as exc:
        print(f"python -m companion: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except ConfigError as exc:
        print(f"python -m companion: error: {exc}", file=sys.stderr)
        return EXIT_USAGE

    def _on_signal(signum: int, frame: FrameType | None) -> None:
        app.stop()

    signal.signal(signal.SIGINT, _on_signal)
    signal.signal(signal.SIGTERM, _on_signal)
    try:
        reason = app.run()
    except LinkError as exc:
        print(f"python -m companion: link failed: {exc}", file=sys.stderr)
        return EXIT_RUNTIME
    st = app.link.stats
    print(f"companion: {reason}; {st.samples} samples, dropped {st.dropped_samples}, gaps {st.gaps}, "
          f"link {app.link.state.value}", file=sys.stderr)
    return EXIT_RUNTIME if reason == LINK_LOST_REASON else EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
