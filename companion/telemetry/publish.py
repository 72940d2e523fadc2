"""Zenoh telemetry publishing for the companion (and the SITL's truth).

Owns: opening a zenoh session from :class:`ZenohOptions` (CLI flags via
:func:`add_zenoh_arguments` / :func:`options_from_args`), the publishers of
``mavftc/<vehicle>/{estimate,severity,event,status}`` and ``sim/<vehicle>/truth``, the
queryable that answers ``mavftc/<vehicle>/status``, decimation of estimates and truth, and
degrading to :class:`NullTelemetry` with one warning when zenoh cannot be used.
Must not touch: the MAVLink link, the FTC math, ``sitl`` (never imported here), wall-clock
decisions of the FTC loop. The key space and payloads live in ``companion.telemetry.schema``.

Zenoh never blocks the FTC loop: every publisher uses ``CongestionControl.DROP`` (a full queue
drops the sample, counted in :attr:`Telemetry.stats`), a put never raises (errors are counted
and warned about once), and the session is opened once at start-up. Use
:func:`open_telemetry` rather than the constructor: it returns a :class:`NullTelemetry` that
does nothing if zenoh is missing or the configuration is wrong, so the caller keeps flying.

Threads: ``publish_*`` are meant for one thread (the FTC loop). The status provider is called
on a zenoh thread when a query arrives; it must be quick and return a snapshot (a dict or a
frozen dataclass), not live mutable state.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import re
import socket
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from companion.telemetry import schema

log = logging.getLogger(__name__)

DEFAULT_LISTEN = "tcp/127.0.0.1:0"
"""Embedded default: a peer listening on loopback on a port chosen at start-up."""

DEFAULT_ROUTER_ENDPOINT = "tcp/127.0.0.1:7447"
"""Where ``python -m tools.router`` listens by default (zenoh's conventional port)."""

MODES = ("peer", "client", "router")

StatusProvider = Callable[[], Any]
"""Returns the current status: a mapping or dataclass with link, severity, strategy, capabilities, config."""


class TelemetryUnavailable(RuntimeError):
    """Zenoh is not installed, or the session could not be opened with the given options."""


class TelemetryConfigError(ValueError):
    """The zenoh options are inconsistent (unknown mode, unreadable config file, bad endpoint)."""


@dataclass(frozen=True)
class ZenohOptions:
    """How to open the telemetry session and what to publish.

    ``listen``/``connect``/``mode`` set to ``None`` mean "the default": with no ``config_file``,
    a peer listening on :data:`DEFAULT_LISTEN` and connecting nowhere, or, when only
    ``connect`` is given, a client of that endpoint (a zenoh router forwards to and from
    clients, not between peers that have gossip off); with a ``config_file``, whatever the
    file says. An endpoint with port 0 gets a free port picked at open time
    (see :attr:`Telemetry.locators`).
    """

    enabled: bool = True
    mode: str | None = None
    connect: tuple[str, ...] | None = None
    listen: tuple[str, ...] | None = None
    config_file: str | None = None
    multicast_scouting: bool = False
    gossip_scouting: bool = False
    estimate_period_ms: int = 20
    """Publish at most one estimate per this many ms of vehicle time (20 → 50 Hz); 0 = every sample."""
    truth_period_ms: int = 20
    """The same for ``sim/<vehicle>/truth``."""

    def __post_init__(self) -> None:
        if self.mode is not None and self.mode not in MODES:
            raise TelemetryConfigError(f"zenoh mode must be one of {', '.join(MODES)}, got {self.mode!r}")
        for name in ("estimate_period_ms", "truth_period_ms"):
            if getattr(self, name) < 0:
                raise TelemetryConfigError(f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ("connect", "listen"):
            value = getattr(self, name)
            if value is not None:
                object.__setattr__(self, name, tuple(value))


@dataclass
class TelemetryStats:
    """Counters of what the publisher did (read by tests, benchmarks and the status summary)."""

    published: dict[str, int] = field(default_factory=dict)
    decimated: int = 0
    unchanged: int = 0
    errors: int = 0
    queries: int = 0


def _free_tcp_port(host: str) -> int:
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def resolve_ephemeral(endpoints: Iterable[str]) -> tuple[str, ...]:
    """Replace port 0 in ``tcp/HOST:0`` (or ``udp``) endpoints by a port free right now.

    Zenoh accepts port 0 but does not report the port it bound; picking it here lets the
    caller print an endpoint that others can ``--connect`` to.
    """
    out = []
    for ep in endpoints:
        proto, _, rest = ep.partition("/")
        addr, sep, meta = rest.partition("?") if "?" in rest else rest.partition("#")
        host, _, port = addr.rpartition(":")
        if proto in ("tcp", "udp") and port == "0" and host:
            bare = host.strip("[]")
            addr = f"{host}:{_free_tcp_port(bare)}"
        out.append(f"{proto}/{addr}{sep}{meta}")
    return tuple(out)


_RUST_LOCATION = re.compile(r"\s+at \S+\.rs:\d+\.?")


def zenoh_error_text(exc: BaseException) -> str:
    """A zenoh error's message without the Rust source locations it carries."""
    return _RUST_LOCATION.sub("", str(exc)).strip()


def _json5(value: Any) -> str:
    return json.dumps(value)


def zenoh_config(
    options: ZenohOptions,
    *,
    default_mode: str = "peer",
    default_listen: Sequence[str] = (DEFAULT_LISTEN,),
    default_connect: Sequence[str] = (),
) -> tuple[Any, tuple[str, ...]]:
    """Build a ``zenoh.Config`` from ``options``; return it with the resolved listen endpoints.

    Raises :class:`TelemetryUnavailable` if zenoh cannot be imported and
    :class:`TelemetryConfigError` for a bad file or endpoint.
    """
    try:
        import zenoh
    except ImportError as exc:
        raise TelemetryUnavailable(f"eclipse-zenoh is not importable: {exc}") from None
    try:
        if options.config_file is not None:
            path = Path(options.config_file)
            if not path.is_file():
                raise TelemetryConfigError(f"zenoh config file not found: {path}")
            config = zenoh.Config.from_file(str(path))
            mode, listen, connect = options.mode, options.listen, options.connect
        else:
            config = zenoh.Config()
            connect = options.connect if options.connect is not None else tuple(default_connect)
            mode = options.mode
            if mode is None:
                # A router forwards to and from clients only (peers must find each other by
                # gossip), so "connect somewhere, listen nowhere" means a client.
                mode = "client" if connect and options.listen is None else default_mode
            if mode == "client":
                listen = options.listen or ()
            else:
                listen = options.listen if options.listen is not None else tuple(default_listen)
            config.insert_json5("scouting/multicast/enabled", _json5(options.multicast_scouting))
            config.insert_json5("scouting/gossip/enabled", _json5(options.gossip_scouting))
        resolved: tuple[str, ...] = ()
        if mode is not None:
            config.insert_json5("mode", _json5(mode))
        if listen is not None and (listen or mode != "client"):
            resolved = resolve_ephemeral(listen)
            config.insert_json5("listen/endpoints", _json5(list(resolved)))
        if connect is not None:
            config.insert_json5("connect/endpoints", _json5(list(connect)))
    except zenoh.ZError as exc:
        raise TelemetryConfigError(f"invalid zenoh configuration: {zenoh_error_text(exc)}") from None
    except OSError as exc:
        raise TelemetryConfigError(f"cannot pick a port for a zenoh listen endpoint: {exc}") from None
    return config, resolved


def open_session(options: ZenohOptions, **defaults: Any) -> tuple[Any, tuple[str, ...]]:
    """Open a zenoh session (see :func:`zenoh_config`); raise :class:`TelemetryUnavailable` on failure."""
    config, locators = zenoh_config(options, **defaults)
    import zenoh

    try:
        return zenoh.open(config), locators
    except zenoh.ZError as exc:
        raise TelemetryUnavailable(f"cannot open zenoh session: {zenoh_error_text(exc)}") from None


class TelemetryPublisher(Protocol):
    """What the companion and the SITL call; implemented by :class:`Telemetry` and :class:`NullTelemetry`."""

    @property
    def enabled(self) -> bool: ...
    @property
    def vehicle(self) -> str: ...
    @property
    def locators(self) -> tuple[str, ...]: ...
    def publish_estimate(
        self, t_boot_ms: int, f_hat: Iterable[float], rotor_f_hat: Iterable[float], residual_norm: float
    ) -> bool: ...
    def publish_severity(
        self, t_boot_ms: int, level: Any, channel: Any, strategy: Any, *, force: bool = False
    ) -> bool: ...
    def publish_event(self, event: Mapping[str, Any] | Any) -> bool: ...
    def publish_status(self, status: Mapping[str, Any] | Any | None = None) -> bool: ...
    def set_status_provider(self, provider: StatusProvider | None) -> None: ...
    def publish_truth(
        self,
        t_boot_ms: int,
        u_fault: Iterable[float],
        rotor_omega_sq_offset: Iterable[float],
        rotor_effectiveness: Iterable[float],
        pos_m: Iterable[float],
        euler_rad: Iterable[float],
        vel_m_s: Iterable[float] | None = None,
    ) -> bool: ...
    def close(self) -> None: ...


class NullTelemetry:
    """A publisher that publishes nothing: used when telemetry is disabled or zenoh is unusable."""

    def __init__(self, vehicle: str = "", reason: str = "disabled") -> None:
        self._vehicle = vehicle
        self.reason = reason
        self.stats = TelemetryStats()

    @property
    def enabled(self) -> bool:
        return False

    @property
    def vehicle(self) -> str:
        return self._vehicle

    @property
    def locators(self) -> tuple[str, ...]:
        return ()

    def publish_estimate(
        self, t_boot_ms: int, f_hat: Iterable[float], rotor_f_hat: Iterable[float], residual_norm: float
    ) -> bool:
        return False

    def publish_severity(
        self, t_boot_ms: int, level: Any, channel: Any, strategy: Any, *, force: bool = False
    ) -> bool:
        return False

    def publish_event(self, event: Mapping[str, Any] | Any) -> bool:
        return False

    def publish_status(self, status: Mapping[str, Any] | Any | None = None) -> bool:
        return False

    def set_status_provider(self, provider: StatusProvider | None) -> None:
        return None

    def publish_truth(
        self,
        t_boot_ms: int,
        u_fault: Iterable[float],
        rotor_omega_sq_offset: Iterable[float],
        rotor_effectiveness: Iterable[float],
        pos_m: Iterable[float],
        euler_rad: Iterable[float],
        vel_m_s: Iterable[float] | None = None,
    ) -> bool:
        return False

    def close(self) -> None:
        return None

    def __enter__(self) -> NullTelemetry:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


class _Decimator:
    """Passes at most one sample per ``period_ms`` of vehicle time; a clock going back (reboot) resets it."""

    __slots__ = ("period_ms", "_next_ms")

    def __init__(self, period_ms: int) -> None:
        self.period_ms = period_ms
        self._next_ms: int | None = None

    def accept(self, t_boot_ms: int) -> bool:
        if self.period_ms <= 0:
            return True
        nxt = self._next_ms
        if nxt is not None and nxt - self.period_ms <= t_boot_ms < nxt:
            return False
        # Align to the period grid so the rate stays exact when samples do not divide it.
        self._next_ms = t_boot_ms - t_boot_ms % self.period_ms + self.period_ms
        return True


class Telemetry:
    """The zenoh publisher of one vehicle. Prefer :func:`open_telemetry`, which never raises.

    ``Telemetry(vehicle, options)`` opens the session and declares the publishers and the status
    queryable; it raises :class:`TelemetryUnavailable` or :class:`TelemetryConfigError`.
    ``session`` lets a caller share an already-open session (it is then not closed here).
    """

    def __init__(self, vehicle: str, options: ZenohOptions | None = None, *, session: Any = None) -> None:
        import zenoh

        self._vehicle = schema.check_vehicle(vehicle)
        self.options = options or ZenohOptions()
        self.stats = TelemetryStats()
        self._provider: StatusProvider | None = None
        self._warned_put = False
        self._last_severity: tuple[Any, Any, Any] | None = None
        self._estimate_gate = _Decimator(self.options.estimate_period_ms)
        self._truth_gate = _Decimator(self.options.truth_period_ms)
        self._estimate_prefix = schema.estimate_prefix(vehicle)
        self._truth_prefix = schema.truth_prefix(vehicle)
        if session is None:
            self._session, self._locators = open_session(self.options)
            self._owns_session = True
        else:
            self._session, self._locators, self._owns_session = session, (), False
        self._closed = False
        self._zerror = zenoh.ZError
        try:
            enc = zenoh.Encoding(schema.ENCODING)
            drop = zenoh.CongestionControl.DROP

            def pub(kind: str, priority: Any) -> Any:
                return self._session.declare_publisher(
                    schema.key(vehicle, kind), encoding=enc, congestion_control=drop, priority=priority
                )

            self._pubs = {
                schema.ESTIMATE: pub(schema.ESTIMATE, zenoh.Priority.DATA),
                schema.SEVERITY: pub(schema.SEVERITY, zenoh.Priority.DATA_HIGH),
                schema.EVENT: pub(schema.EVENT, zenoh.Priority.DATA_HIGH),
                schema.STATUS: pub(schema.STATUS, zenoh.Priority.DATA),
                schema.TRUTH: pub(schema.TRUTH, zenoh.Priority.DATA_LOW),
            }
            self._queryable = self._session.declare_queryable(
                schema.key(vehicle, schema.STATUS), self._on_query, complete=True
            )
        except zenoh.ZError as exc:
            self.close()
            raise TelemetryUnavailable(f"cannot declare zenoh publishers: {zenoh_error_text(exc)}") from None
        log.info(
            "zenoh telemetry for %s: %s, listening on %s",
            vehicle,
            self.options.mode or ("config file" if self.options.config_file else "peer"),
            ", ".join(self._locators) or "(nothing)",
        )

    # -- properties ---------------------------------------------------------------------------
    @property
    def enabled(self) -> bool:
        return not self._closed

    @property
    def vehicle(self) -> str:
        return self._vehicle

    @property
    def locators(self) -> tuple[str, ...]:
        """The endpoints this session listens on (port 0 resolved), for others to ``--connect`` to."""
        return self._locators

    @property
    def session(self) -> Any:
        return self._session

    # -- publishing ----------------------------------------------------------------------------
    def _put(self, kind: str, data: bytes) -> bool:
        if self._closed:
            return False
        try:
            self._pubs[kind].put(data)
        except self._zerror as exc:  # a closed or broken session must never reach the FTC loop
            self.stats.errors += 1
            if not self._warned_put:
                self._warned_put = True
                log.warning(
                    "zenoh telemetry: publishing %s failed (%s); further failures are only counted", kind, exc
                )
            return False
        pub = self.stats.published
        pub[kind] = pub.get(kind, 0) + 1
        return True

    def publish_estimate(
        self, t_boot_ms: int, f_hat: Iterable[float], rotor_f_hat: Iterable[float], residual_norm: float
    ) -> bool:
        """Publish the observer's estimate unless decimated; return whether it was sent."""
        if not self._estimate_gate.accept(t_boot_ms):
            self.stats.decimated += 1
            return False
        return self._put(
            schema.ESTIMATE,
            schema.encode_estimate(self._estimate_prefix, t_boot_ms, f_hat, rotor_f_hat, residual_norm),
        )

    def publish_severity(
        self, t_boot_ms: int, level: Any, channel: Any, strategy: Any, *, force: bool = False
    ) -> bool:
        """Publish when (level, channel, strategy) changed since the last call, or when ``force``."""
        current = (level, channel, strategy)
        if not force and current == self._last_severity:
            self.stats.unchanged += 1
            return False
        self._last_severity = current
        return self._put(
            schema.SEVERITY,
            schema.encode(schema.severity_payload(self._vehicle, t_boot_ms, level, channel, strategy)),
        )

    def publish_event(self, event: Mapping[str, Any] | Any) -> bool:
        """Publish one companion event (the JSONL event object, unchanged, under ``event``)."""
        return self._put(schema.EVENT, schema.encode(schema.event_payload(self._vehicle, event)))

    def set_status_provider(self, provider: StatusProvider | None) -> None:
        """Set the callable that the status queryable (and :meth:`publish_status`) reads."""
        self._provider = provider

    def _status_bytes(self, status: Any | None) -> bytes:
        if status is None:
            status = self._provider() if self._provider is not None else {}
        return schema.encode(schema.status_payload(self._vehicle, status))

    def publish_status(self, status: Mapping[str, Any] | Any | None = None) -> bool:
        """Publish ``status`` (or the provider's current one) on ``mavftc/<v>/status`` (e.g. at 1 Hz)."""
        try:
            data = self._status_bytes(status)
        except schema.SchemaError as exc:
            self.stats.errors += 1
            log.warning("zenoh telemetry: bad status: %s", exc)
            return False
        return self._put(schema.STATUS, data)

    def publish_truth(
        self,
        t_boot_ms: int,
        u_fault: Iterable[float],
        rotor_omega_sq_offset: Iterable[float],
        rotor_effectiveness: Iterable[float],
        pos_m: Iterable[float],
        euler_rad: Iterable[float],
        vel_m_s: Iterable[float] | None = None,
    ) -> bool:
        """SITL only: publish the simulator's truth on ``sim/<v>/truth`` unless decimated."""
        if not self._truth_gate.accept(t_boot_ms):
            self.stats.decimated += 1
            return False
        data = schema.encode_truth(
            self._truth_prefix,
            t_boot_ms,
            u_fault,
            rotor_omega_sq_offset,
            rotor_effectiveness,
            pos_m,
            euler_rad,
            vel_m_s,
        )
        return self._put(schema.TRUTH, data)

    # -- queryable -----------------------------------------------------------------------------
    def _on_query(self, query: Any) -> None:
        self.stats.queries += 1
        try:
            data = self._status_bytes(None)
        except Exception as exc:  # a provider bug must become a reply error, not kill zenoh's thread
            try:
                query.reply_err(f"status provider failed: {type(exc).__name__}: {exc}".encode())
            except Exception:  # the querier may be gone
                pass
            return
        try:
            query.reply(schema.key(self._vehicle, schema.STATUS), data, encoding=schema.ENCODING)
        except Exception as exc:  # the querier may be gone or the session closing
            log.debug("zenoh telemetry: status reply failed: %s", exc)

    # -- lifetime ------------------------------------------------------------------------------
    def close(self) -> None:
        """Undeclare everything and close the session (if owned). Idempotent."""
        if self._closed:
            return
        self._closed = True
        for ent in [*getattr(self, "_pubs", {}).values(), getattr(self, "_queryable", None)]:
            if ent is not None:
                try:
                    ent.undeclare()
                except Exception:  # closing must not fail
                    pass
        if self._owns_session:
            try:
                self._session.close()
            except Exception:  # closing must not fail
                pass

    def __enter__(self) -> Telemetry:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


def open_telemetry(
    vehicle: str, options: ZenohOptions | None = None, *, logger: logging.Logger | None = None
) -> Telemetry | NullTelemetry:
    """Open the vehicle's telemetry, or return a :class:`NullTelemetry` after ONE warning.

    Never raises for zenoh problems (missing package, bad endpoint, unreadable config file);
    an invalid vehicle name is a programming error and still raises :class:`InvalidVehicleName`.
    """
    options = options or ZenohOptions()
    schema.check_vehicle(vehicle)
    if not options.enabled:
        return NullTelemetry(vehicle, "disabled")
    try:
        return Telemetry(vehicle, options)
    except (TelemetryUnavailable, TelemetryConfigError) as exc:
        (logger or log).warning("zenoh telemetry disabled for %s, flying on without it: %s", vehicle, exc)
        return NullTelemetry(vehicle, str(exc))


# -- command line ----------------------------------------------------------------------------------
def add_zenoh_arguments(parser: argparse.ArgumentParser, *, publisher: bool = True) -> Any:
    """Add the ``--zenoh-*`` flags to ``parser`` (the companion's and the SITL's CLIs share them).

    ``publisher=False`` leaves out the period flags (a CLI adds its own, as ``sitl serve`` does
    with ``--zenoh-truth-period-ms``). Returns the argument group, for such additions.
    """
    g = parser.add_argument_group("zenoh telemetry")
    g.add_argument(
        "--zenoh-connect",
        action="append",
        metavar="ENDPOINT",
        help="connect to ENDPOINT (e.g. tcp/127.0.0.1:7447 for tools.router); repeatable",
    )
    g.add_argument(
        "--zenoh-listen",
        action="append",
        metavar="ENDPOINT",
        help=f"listen on ENDPOINT (default {DEFAULT_LISTEN}, a free loopback port); repeatable",
    )
    g.add_argument(
        "--zenoh-config", metavar="FILE", help="zenoh JSON5 config file (replaces the loopback defaults)"
    )
    g.add_argument("--zenoh-mode", choices=MODES, help="session mode (default peer)")
    g.add_argument(
        "--zenoh-multicast-scouting", action="store_true", help="enable multicast scouting (off by default)"
    )
    g.add_argument("--zenoh-gossip", action="store_true", help="enable gossip scouting (off by default)")
    if publisher:
        g.add_argument(
            "--zenoh-estimate-period-ms",
            type=int,
            default=ZenohOptions.estimate_period_ms,
            metavar="MS",
            help="at most one estimate per MS of vehicle time; 0 = every sample (default %(default)s)",
        )
        g.add_argument(
            "--zenoh-truth-period-ms",
            type=int,
            default=ZenohOptions.truth_period_ms,
            metavar="MS",
            help="the same for simulator truth (default %(default)s)",
        )
    g.add_argument("--no-zenoh", action="store_true", help="do not publish telemetry")
    return g


def options_from_args(ns: argparse.Namespace) -> ZenohOptions:
    """The :class:`ZenohOptions` of parsed ``--zenoh-*`` flags (raises :class:`TelemetryConfigError`)."""
    kwargs: dict[str, Any] = {
        "enabled": not getattr(ns, "no_zenoh", False),
        "mode": getattr(ns, "zenoh_mode", None),
        "connect": tuple(ns.zenoh_connect) if getattr(ns, "zenoh_connect", None) else None,
        "listen": tuple(ns.zenoh_listen) if getattr(ns, "zenoh_listen", None) else None,
        "config_file": getattr(ns, "zenoh_config", None),
        "multicast_scouting": bool(getattr(ns, "zenoh_multicast_scouting", False)),
        "gossip_scouting": bool(getattr(ns, "zenoh_gossip", False)),
    }
    for name in ("estimate_period_ms", "truth_period_ms"):
        value = getattr(ns, f"zenoh_{name}", None)
        if value is not None:
            kwargs[name] = int(value)
    return ZenohOptions(**kwargs)


def _options_replace(options: ZenohOptions, **changes: Any) -> ZenohOptions:
    return dataclasses.replace(options, **changes)


def _demo_status(tel: Telemetry | NullTelemetry) -> StatusProvider:
    def status() -> dict[str, Any]:
        return {
            "link": {"state": "ok"},
            "severity": "NA",
            "strategy": "none",
            "capabilities": ["synthetic"],
            "config": {"source": "python -m companion.telemetry.publish"},
            "published": dict(tel.stats.published),
        }

    return status


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m companion.telemetry.publish``: publish a synthetic vehicle, to check the plumbing.

    Useful on a real companion computer too (is telemetry reaching the ground station?);
    it publishes estimates at ``--rate-hz``, a severity change, an event, and answers status.
    """
    import math
    import sys
    import time

    p = argparse.ArgumentParser(prog="python -m companion.telemetry.publish", description=main.__doc__)
    p.add_argument("--vehicle", action="append", help="vehicle name; repeatable (default: demo)")
    p.add_argument("--rate-hz", type=float, default=50.0, help="estimate rate per vehicle (default 50)")
    p.add_argument("--duration", type=float, default=5.0, metavar="S", help="seconds to publish (default 5)")
    p.add_argument(
        "--count", type=int, default=0, help="stop after this many estimates per vehicle (0: use --duration)"
    )
    p.add_argument(
        "--start-delay",
        type=float,
        default=0.0,
        metavar="S",
        help="wait before publishing (let subscribers match)",
    )
    p.add_argument(
        "--linger", type=float, default=0.3, metavar="S", help="keep the sessions open after publishing"
    )
    add_zenoh_arguments(p)
    ns = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        options = options_from_args(ns)
    except TelemetryConfigError as exc:
        p.error(str(exc))
    # Every sample is published (no decimation): the rate is set by --rate-hz.
    options = _options_replace(options, estimate_period_ms=0, truth_period_ms=0)
    vehicles = ns.vehicle or ["demo"]
    tels = [open_telemetry(v, options) for v in vehicles]
    for tel in tels:
        tel.set_status_provider(_demo_status(tel))
    print(" ".join(loc for tel in tels for loc in tel.locators) or "-", flush=True)
    time.sleep(ns.start_delay)
    period_s = 1.0 / ns.rate_hz
    t0 = time.monotonic()
    n = 0
    try:
        while True:
            t_s = n * period_s
            if (ns.count and n >= ns.count) or (not ns.count and t_s >= ns.duration):
                break
            t_boot_ms = int(round(t_s * 1000))
            for i, tel in enumerate(tels):
                f = 0.5 * math.sin(t_s + i) if t_s > 1.0 else 0.0
                tel.publish_estimate(t_boot_ms, [f, 0.0, 0.0, 0.0], [f, 0.0, 0.0, 0.0], abs(f))
                level = "PFTA" if t_s > 1.0 else "NA"
                tel.publish_severity(
                    t_boot_ms, level, 0 if t_s > 1.0 else None, "compensate" if t_s > 1.0 else "none"
                )
                if n == 0:
                    tel.publish_event({"t_boot_ms": t_boot_ms, "kind": "start", "detail": "synthetic"})
                    tel.publish_status()
            n += 1
            delay = t0 + n * period_s - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        time.sleep(ns.linger)
    except KeyboardInterrupt:
        pass
    finally:
        for tel in tels:
            tel.close()
    print(f"published {n} estimates per vehicle for {len(tels)} vehicle(s)", file=sys.stderr, flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
