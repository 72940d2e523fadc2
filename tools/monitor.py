"""``python -m tools.monitor``: a live terminal table of every vehicle on the telemetry plane.

Owns: subscribing to ``mavftc/**`` and ``sim/**``, querying each new vehicle's status once,
folding samples into one row per vehicle (severity, channel, strategy, largest estimate with
its unit and generalized input beside the SITL's true fault on that input when it publishes
its truth, link state, rates), drawing it (one table redrawn in place on a terminal by rich's
``Live``, worst severity first and coloured by it; plain lines otherwise),
and recording every sample to a JSONL file.
Must not touch: the vehicles (it only listens and queries), ``sitl`` internals.

Output modes: on a terminal, the table is redrawn in place at ``--refresh-hz``; when stdout is
not a terminal, or with ``--log``, each severity/event/status sample is printed as a line as it
arrives; ``--once``
collects for ``--duration`` seconds (default 2) and prints one summary line per vehicle. In
every mode a summary line per vehicle is printed at exit. Once subscribed, the monitor says
``monitoring mavftc/** sim/**`` on stderr.

Record format (``--record FILE.jsonl``), one sample per line:
``{"t_wall_s": <unix time>, "key": "mavftc/v1/estimate", "payload": {...}}`` (or ``"error"``
and ``"raw"`` when a payload does not decode).
"""

from __future__ import annotations

import argparse
import json
import queue
import re
import signal
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from types import FrameType
from typing import Any, TextIO

from rich.console import Console
from rich.live import Live
from rich.table import Table
from rich.text import Text

from companion.telemetry import schema
from companion.telemetry.publish import (
    DEFAULT_ROUTER_ENDPOINT,
    TelemetryConfigError,
    TelemetryUnavailable,
    ZenohOptions,
    open_session,
)

STALE_AFTER_S = 2.0
STATUS_QUERY_TIMEOUT_S = 2.0


@dataclass
class VehicleRow:
    """What the monitor knows of one vehicle, folded from its samples."""

    vehicle: str
    counts: dict[str, int] = field(default_factory=dict)
    level: Any = None
    channel: Any = None
    strategy: Any = None
    link: Any = None
    max_f_hat: float | None = None
    max_f_hat_index: int | None = None
    residual_norm: float | None = None
    t_boot_ms: int | None = None
    truth_max_u_fault: float | None = None
    #: the SITL's true generalized-input fault (U_T, U_phi, U_theta, U_psi), when it publishes truth
    truth_u_fault: tuple[float | None, ...] = ()
    last_event: Any = None
    first_wall_s: float = 0.0
    last_wall_s: float = 0.0
    errors: int = 0

    def rate_hz(self, kind: str) -> float:
        span = self.last_wall_s - self.first_wall_s
        n = self.counts.get(kind, 0)
        return (n - 1) / span if n > 1 and span > 0 else 0.0

    def apply(self, kind: str, payload: dict[str, Any], wall_s: float) -> None:
        if not self.counts:
            self.first_wall_s = wall_s
        self.last_wall_s = wall_s
        self.counts[kind] = self.counts.get(kind, 0) + 1
        if kind == schema.ESTIMATE:
            self.t_boot_ms = payload["t_boot_ms"]
            values = [abs(v) if v is not None else -1.0 for v in payload["f_hat"]]
            if values:
                i = max(range(len(values)), key=values.__getitem__)
                self.max_f_hat_index, self.max_f_hat = i, (values[i] if values[i] >= 0 else None)
            self.residual_norm = payload["residual_norm"]
        elif kind == schema.SEVERITY:
            self.level, self.channel, self.strategy = (
                payload["level"],
                payload["channel"],
                payload["strategy"],
            )
        elif kind == schema.STATUS:
            link = payload.get("link")
            self.link = link.get("state", link) if isinstance(link, dict) else link
            if self.level is None:
                sev = payload.get("severity")
                self.level = sev.get("level", sev) if isinstance(sev, dict) else sev
            if self.strategy is None:
                self.strategy = payload.get("strategy")
        elif kind == schema.EVENT:
            ev = payload["event"]
            self.last_event = ev.get("kind", ev.get("type", ev)) if isinstance(ev, dict) else ev
        elif kind == schema.TRUTH:
            self.truth_u_fault = tuple(payload["u_fault"])
            u = [abs(v) for v in self.truth_u_fault if v is not None]
            self.truth_max_u_fault = max(u) if u else None

    def summary(self, now_s: float) -> str:
        age = now_s - self.last_wall_s
        fields = {
            "vehicle": self.vehicle,
            "severity": self.level,
            "channel": self.channel,
            "strategy": self.strategy,
            "max_f_hat": _fmt(self.max_f_hat),
            "max_f_hat_index": self.max_f_hat_index,
            "max_f_hat_unit": (F_HAT_CHANNELS[self.max_f_hat_index][1].replace(" ", "")
                               if self.max_f_hat_index is not None
                               and 0 <= self.max_f_hat_index < len(F_HAT_CHANNELS) else None),
            "link": self.link,
            "stale": "yes" if age > STALE_AFTER_S else "no",
            "t_boot_ms": self.t_boot_ms,
            "estimates": self.counts.get(schema.ESTIMATE, 0),
            "estimate_hz": f"{self.rate_hz(schema.ESTIMATE):.1f}",
            "events": self.counts.get(schema.EVENT, 0),
            "truth": self.counts.get(schema.TRUTH, 0),
            "truth_max_u_fault": _fmt(self.truth_max_u_fault),
            "errors": self.errors,
        }
        return " ".join(f"{k}={'-' if v is None else v}" for k, v in fields.items())


def _fmt(x: float | None) -> str | None:
    return None if x is None else f"{x:.4g}"


#: f_hat / u_fault index → (generalized input, unit): thrust U_T [N], torques U_phi/theta/psi [N m]
F_HAT_CHANNELS = (("U_T", "N"), ("U_phi", "N m"), ("U_theta", "N m"), ("U_psi", "N m"))


def with_unit(value: float | None, index: int | None) -> str:
    """``4.5 N U_T``: a largest |f_hat| with its unit and channel (``-`` when unknown)."""
    if value is None:
        return "-"
    if index is None or not 0 <= index < len(F_HAT_CHANNELS):
        return f"{value:.3g}"
    name, unit = F_HAT_CHANNELS[index]
    return f"{value:.3g} {unit} {name}"


#: severity levels, mildest first: a row's rank is its index (unknown ranks below NA)
SEVERITY_ORDER = ("NA", "PFTA", "AFTA", "PARKING", "ROTOR_LOST")
#: the colour of each level in the live table, and of a row whose vehicle went quiet or lost its link
SEVERITY_STYLE = {"NA": "green", "PFTA": "yellow", "AFTA": "dark_orange", "PARKING": "bold red",
                  "ROTOR_LOST": "bold white on red"}
STALE_STYLE = "dim"
LINK_LOST_STYLE = "bold red"


def severity_rank(level: Any) -> int:
    try:
        return SEVERITY_ORDER.index(str(level))
    except ValueError:
        return -1


def is_stale(row: VehicleRow, now_s: float) -> bool:
    return now_s - row.last_wall_s > STALE_AFTER_S


def natural_key(name: str) -> tuple[tuple[int, int | str], ...]:
    """``v2`` before ``v10``: digit runs compare as numbers."""
    return tuple((0, int(part)) if part.isdigit() else (1, part) for part in re.split(r"(\d+)", name) if part)


def by_severity(rows: dict[str, VehicleRow], now_s: float) -> list[VehicleRow]:
    """Worst first: the highest severity, then a lost link, then a quiet vehicle, then by name."""
    return sorted(rows.values(), key=lambda r: (-severity_rank(r.level), str(r.link) != "lost",
                                                not is_stale(r, now_s), natural_key(r.vehicle)))


def truth_on_channel(row: VehicleRow) -> str:
    """The true fault on the input of the largest |f_hat| (``-`` without published truth)."""
    i = row.max_f_hat_index
    if i is None or not 0 <= i < len(row.truth_u_fault) or row.truth_u_fault[i] is None:
        return "-" if row.truth_max_u_fault is None else f"max {row.truth_max_u_fault:.3g}"
    return with_unit(abs(float(row.truth_u_fault[i])), i)  # type: ignore[arg-type]


LIVE_COLUMNS = ("vehicle", "severity", "ch", "strategy", "max|f̂|", "truth", "link", "est Hz", "age s",
                "events")


def live_table(rows: dict[str, VehicleRow], now_s: float) -> Table:
    """The terminal's one table: a row per vehicle, worst severity first, coloured by it."""
    t = Table(title=f"mavftc monitor: {len(rows)} vehicles", expand=False, pad_edge=False)
    for name in LIVE_COLUMNS:
        t.add_column(name, justify="left" if name in ("vehicle", "severity", "strategy", "link") else "right",
                     no_wrap=True)
    for r in by_severity(rows, now_s):
        level = str(r.level or "-")
        stale = is_stale(r, now_s)
        style = STALE_STYLE if stale else SEVERITY_STYLE.get(level, "")
        link = Text(str(r.link or "-"), style=LINK_LOST_STYLE if str(r.link) == "lost" else "")
        t.add_row(r.vehicle, Text(level, style=SEVERITY_STYLE.get(level, "")),
                  "-" if r.channel is None else str(r.channel), str(r.strategy or "-"),
                  with_unit(r.max_f_hat, r.max_f_hat_index), truth_on_channel(r), link,
                  f"{r.rate_hz(schema.ESTIMATE):.1f}", f"{now_s - r.last_wall_s:.1f}",
                  str(r.counts.get(schema.EVENT, 0)), style=style)
    return t


class Monitor:
    """Folds telemetry samples into rows; the zenoh callbacks only enqueue (they run on zenoh threads)."""

    def __init__(self, session: Any, *, record: TextIO | None = None, query_status: bool = True) -> None:
        self.session = session
        self.rows: dict[str, VehicleRow] = {}
        self.unparsed = 0
        self._record = record
        self._query_status = query_status
        self._inbox: queue.SimpleQueue[tuple[float, str, bytes]] = queue.SimpleQueue()
        self._subs = [
            session.declare_subscriber(f"{schema.ROOT}/**", self._on_sample),
            session.declare_subscriber(f"{schema.SIM_ROOT}/**", self._on_sample),
        ]

    def _on_sample(self, sample: Any) -> None:
        self._inbox.put((time.time(), str(sample.key_expr), sample.payload.to_bytes()))

    def _on_reply(self, reply: Any) -> None:
        ok = reply.ok
        if ok is not None:
            self._on_sample(ok)

    def drain(self, on_line: Any = None) -> int:
        """Process queued samples on the caller's thread; return how many."""
        n = 0
        while True:
            try:
                wall_s, key_expr, data = self._inbox.get_nowait()
            except queue.Empty:
                return n
            n += 1
            line = self._handle(wall_s, key_expr, data)
            if line and on_line is not None:
                on_line(line)

    def _handle(self, wall_s: float, key_expr: str, data: bytes) -> str | None:
        try:
            root, vehicle, kind = schema.parse_key(key_expr)
        except schema.SchemaError:
            self.unparsed += 1
            return None
        row = self.rows.get(vehicle)
        if row is None:
            row = self.rows[vehicle] = VehicleRow(vehicle)
            if self._query_status and kind != schema.STATUS and root == schema.ROOT:
                self.session.get(
                    schema.key(vehicle, schema.STATUS), self._on_reply, timeout=STATUS_QUERY_TIMEOUT_S
                )
        try:
            payload = schema.decode(data, kind)
        except schema.SchemaError as exc:
            row.errors += 1
            self._write(
                {
                    "t_wall_s": wall_s,
                    "key": key_expr,
                    "error": str(exc),
                    "raw": data.decode("utf-8", "replace"),
                }
            )
            return None
        row.apply(kind, payload, wall_s)
        self._write({"t_wall_s": wall_s, "key": key_expr, "payload": payload})
        if kind in (schema.SEVERITY, schema.EVENT, schema.STATUS):
            body = {k: v for k, v in payload.items() if k not in ("schema", "kind", "vehicle")}
            return f"{key_expr} {json.dumps(body, separators=(',', ':'))}"
        return None

    def _write(self, obj: dict[str, Any]) -> None:
        if self._record is not None:
            self._record.write(json.dumps(obj, separators=(",", ":")) + "\n")

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m tools.monitor", description=__doc__.split("\n")[0])
    p.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help=f"endpoint to connect to, repeatable (default: {DEFAULT_ROUTER_ENDPOINT})",
    )
    p.add_argument(
        "--listen", action="append", metavar="ENDPOINT", help="also listen on ENDPOINT (peers connect to us)"
    )
    p.add_argument("--config", metavar="FILE", help="zenoh JSON5 config file")
    p.add_argument("--mode", choices=("peer", "client"), default=None, help="session mode (default peer)")
    p.add_argument("--record", metavar="FILE.jsonl", help="append every sample to this JSONL file")
    p.add_argument(
        "--duration",
        type=float,
        metavar="S",
        help="exit after S seconds (default: until Ctrl-C; 2 with --once)",
    )
    p.add_argument(
        "--once", action="store_true", help="collect, then print one summary line per vehicle and exit"
    )
    p.add_argument(
        "--refresh-hz", type=float, default=4.0, help="table redraw rate on a terminal (default 4)"
    )
    p.add_argument("--no-status-query", action="store_true", help="do not query a new vehicle's status")
    p.add_argument("--log", action="store_true",
                   help="plain lines as samples arrive, even on a terminal (no live table)")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    ns = build_parser().parse_args(argv)
    default_connect = () if (ns.listen or ns.config) else (DEFAULT_ROUTER_ENDPOINT,)
    try:
        options = ZenohOptions(
            mode=ns.mode,
            connect=tuple(ns.connect) if ns.connect else None,
            listen=tuple(ns.listen) if ns.listen else None,
            config_file=ns.config,
        )
        session, _locators = open_session(options, default_listen=(), default_connect=default_connect)
    except (TelemetryUnavailable, TelemetryConfigError) as exc:
        print(f"tools.monitor: {exc}", file=sys.stderr)
        return 2
    duration_s = ns.duration if ns.duration is not None else (2.0 if ns.once else None)
    live = sys.stdout.isatty() and not ns.once and not ns.log
    stop = threading.Event()

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    record = open(ns.record, "a", encoding="utf-8") if ns.record else None  # noqa: SIM115 - closed in finally
    mon = Monitor(session, record=record, query_status=not ns.no_status_query)
    # Readiness on stderr (stdout carries the data): scripts and tests wait for this line.
    print(f"monitoring {schema.ROOT}/** {schema.SIM_ROOT}/**", file=sys.stderr, flush=True)
    on_line = None if (live or ns.once) else (lambda line: print(line, flush=True))
    t_end = None if duration_s is None else time.monotonic() + duration_s
    period_s = 1.0 / max(ns.refresh_hz, 0.1)
    # the live view redraws only when told (auto_refresh off): one drain, one draw per period
    view = Live(live_table(mon.rows, time.time()), console=Console(), auto_refresh=False,
                screen=False) if live else None
    try:
        if view is not None:
            view.start()
        while not stop.is_set():
            now = time.monotonic()
            if t_end is not None and now >= t_end:
                break
            mon.drain(on_line)
            if view is not None:
                view.update(live_table(mon.rows, time.time()), refresh=True)
            stop.wait(period_s if t_end is None else min(period_s, max(t_end - now, 0.0)))
        mon.drain(on_line)
    finally:
        if view is not None:
            view.stop()
        mon.close()
        session.close()
        if record is not None:
            record.close()
    now_s = time.time()
    for name in sorted(mon.rows):
        print(mon.rows[name].summary(now_s), flush=True)
    if not mon.rows:
        print("no vehicles seen", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
