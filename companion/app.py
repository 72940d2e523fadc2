"""The companion application: link → observers → severity → supervisor → adapter, plus outputs.

Owns: the wiring and the per-sample loop; choosing the adapter by the autopilot's HEARTBEAT
(or ``--adapter``); link-loss handling (observers frozen while lost and re-initialised on
reconnect, no commands on stale data); the FTC_STATUS message at a modest rate and a
STATUSTEXT on every severity change; the events / trace / tlog outputs. Must not touch:
pymavlink (the link owns it), the observer or classifier math, ``sitl``.

Time: every decision is made on the autopilot's clock (``Sample.t_boot_ms``); the only other
clock used here is ``link.now_s`` (the link's: wall time live, tlog time in a replay) for the
command retries, the FTC_STATUS rate and the flush schedule.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from companion.adapters.base import (
    Adapter,
    AdapterStatus,
    AutopilotIdentity,
    CommandEvent,
    CommandOutcome,
    capability_names,
)
from companion.adapters.sitl import SitlAdapter
from companion.dialect import mavftc
from companion.link import Link, LinkConfig, LinkEvent, LinkState
from companion.observers import CHANNELS, Estimate, ObserverBank
from companion.outputs import Outputs
from companion.samples import Sample
from companion.vehicle import VehicleProfile

#: What the companion can do without an autopilot that takes commands (or in a replay).
MONITOR_CAPABILITIES = (mavftc.MAVFTC_CAPABILITY_DETECTION | mavftc.MAVFTC_CAPABILITY_ESTIMATION
                        | mavftc.MAVFTC_CAPABILITY_ISOLATION)

_CHANNEL_ENUM = {"thrust": mavftc.MAVFTC_CHANNEL_THRUST, "roll": mavftc.MAVFTC_CHANNEL_ROLL,
                 "pitch": mavftc.MAVFTC_CHANNEL_PITCH, "yaw": mavftc.MAVFTC_CHANNEL_YAW,
                 "rotor": mavftc.MAVFTC_CHANNEL_ROTOR}
_STRATEGY_NAMES = {v: e.name.removeprefix("MAVFTC_STRATEGY_")
                   for v, e in mavftc.enums["MAVFTC_STRATEGY"].items() if not e.name.endswith("ENUM_END")}
_PARKING_NAMES = {v: e.name.removeprefix("MAVFTC_PARKING_")
                  for v, e in mavftc.enums["MAVFTC_PARKING_PHASE"].items() if not e.name.endswith("ENUM_END")}
SEVERITY_NAMES = ("NA", "PFTA", "AFTA", "PARKING")
_STATUSTEXT_SEVERITY = (mavftc.MAV_SEVERITY_INFO, mavftc.MAV_SEVERITY_NOTICE,
                        mavftc.MAV_SEVERITY_WARNING, mavftc.MAV_SEVERITY_CRITICAL)


class MonitorOnlyAdapter:
    """For autopilots without an adapter yet (ArduPilot, PX4: issue 7) and for ``--adapter none``.

    Detects, estimates and isolates; commands nothing and says so once per action kind.
    """

    name = "monitor"
    capabilities = MONITOR_CAPABILITIES

    def __init__(self, reason: str) -> None:
        self.status = AdapterStatus()
        self.reason = reason
        self._said: set[str] = set()

    def apply(self, action: Any, t_boot_ms: int, now_s: float) -> None:
        kind = type(action).__name__
        if kind not in self._said:
            self._said.add(kind)
            self.status.notes.append(f"{kind} not commanded: {self.reason}")

    def stream(self, t_boot_ms: int, now_s: float) -> None:
        pass

    def on_link_lost(self) -> None:
        pass


@dataclass(frozen=True)
class AppConfig:
    master: str
    vehicle: str
    bounds: Path | None = None
    events: Path | None = None
    trace: Path | None = None
    tlog: Path | None = None
    dry_run: bool = False
    sysid: int = 1
    adapter: str = "auto"  # auto | sitl | none
    status_rate_hz: float = 5.0
    #: Stop after this long on the link's clock (None: until EOF / signal).
    duration_s: float | None = None
    stream_rate_hz: float = 100.0


def choose_adapter(kind: str, autopilot: AutopilotIdentity, link: Link) -> Adapter:
    if kind == "none":
        return MonitorOnlyAdapter("--adapter none")
    if kind == "sitl" or (kind == "auto" and autopilot.autopilot == mavftc.MAV_AUTOPILOT_GENERIC):
        return SitlAdapter(autopilot, link.send, link.commands, link.profile.n_rotors)
    names = {mavftc.MAV_AUTOPILOT_ARDUPILOTMEGA: "ArduPilot", mavftc.MAV_AUTOPILOT_PX4: "PX4"}
    who = names.get(autopilot.autopilot, f"MAV_AUTOPILOT {autopilot.autopilot}")
    return MonitorOnlyAdapter(f"no adapter for {who} yet (monitoring only)")


class Companion:
    """One companion run over one link. ``run()`` until EOF, ``stop()`` or ``duration_s``."""

    def __init__(self, cfg: AppConfig, profile: VehicleProfile, *, link: Link | None = None,
                 decider: Any = None, observers: Any = None) -> None:
        self.cfg = cfg
        self.profile = profile
        self.outputs = Outputs(cfg.events, cfg.trace, cfg.tlog, channels=CHANNELS, n_rotors=profile.n_rotors)
        self.link = link or Link(
            cfg.master, profile,
            LinkConfig(source_system=cfg.sysid, dry_run=cfg.dry_run, stream_rate_hz=cfg.stream_rate_hz),
            on_message=self.outputs.tlog_packet,
        )
        self.observers = observers or ObserverBank(profile)
        self.decider = decider if decider is not None else make_decider(profile, cfg.bounds)
        self.adapter: Adapter | None = None
        self._stop = False
        self._t_ms = 0
        self._last_estimate: Estimate | None = None
        self._severity = 0
        self._severity_channel = "none"
        self._next_status_s = -math.inf
        self._start_s: float | None = None
        self._reinit_pending = False
        self.samples = 0
        self.sample_work_s: list[float] = []  # per-sample processing time, when measuring
        self.measure = False
        self.outputs.event(0, "start", vehicle=profile.name, master=cfg.master, dry_run=cfg.dry_run,
                           replay=self.link.replay)

    # -- loop ----------------------------------------------------------------------------
    def stop(self) -> None:
        self._stop = True

    def run(self, should_stop: Callable[[], bool] | None = None) -> str:
        """Run until EOF (replay), stop(), ``should_stop()`` or the duration; returns why."""
        reason = "stopped"
        try:
            while True:
                if self._stop or (should_stop is not None and should_stop()):
                    break
                if self.link.eof:
                    reason = "eof"
                    break
                if self.cfg.duration_s is not None:
                    now = self.link.now_s
                    if self._start_s is None:
                        self._start_s = now
                    elif now - self._start_s >= self.cfg.duration_s:
                        reason = "duration"
                        break
                self.step()
        finally:
            self.close(reason)
        return reason

    def step(self, timeout_s: float = 0.02) -> None:
        r = self.link.poll(max_messages=500, timeout_s=timeout_s)
        for ev in r.events:
            self._on_link_event(ev)
        for msg in r.messages:
            self._on_message(msg)
        measure = self.measure
        for s in r.samples:
            if measure:
                t0 = time.perf_counter()
                self.process(s)
                self.sample_work_s.append(time.perf_counter() - t0)
            else:
                self.process(s)
        self._drain_commands()
        self._maybe_status()
        self.outputs.tick(self.link.now_s)

    def close(self, reason: str = "stopped") -> None:
        st = self.link.stats
        self.outputs.event(self.link.t_boot_ms, "stop", reason=reason, samples=st.samples,
                           dropped={"duplicate": st.duplicate, "out_of_order": st.out_of_order,
                                    "late": st.late, "non_finite": st.non_finite,
                                    "incomplete": st.incomplete, "while_lost": st.while_lost},
                           gaps=st.gaps, messages_in=st.messages_in, messages_out=st.messages_out)
        self.outputs.flush()
        self.outputs.close()
        self.link.close()

    # -- per sample ------------------------------------------------------------------------
    def process(self, s: Sample) -> None:
        self.samples += 1
        self._t_ms = s.t_boot_ms
        if self._reinit_pending:
            self.observers.reinitialise()
            self._reinit_pending = False
        est = self.observers.step(s)
        self._last_estimate = est
        t = s.t_boot_ms
        for ch in est.new_detections:
            self.outputs.event(t, "detection", channel=ch, residual=est.residuals[CHANNELS.index(ch)])
        if est.isolation_changed:
            iso = est.isolation
            if iso is not None:
                self.outputs.event(t, "isolation", rotor=iso.rotor, magnitude=iso.magnitude, unit=iso.unit,
                                   effectiveness=est.effectiveness[iso.rotor - 1])
            else:
                self.outputs.event(t, "isolation", rotor=0, magnitude=0.0, unit="rad2/s2", cleared=True)
        adapter = self.adapter
        now = self.link.now_s
        if self.decider is not None:
            decision = self.decider.step(s, est)
            if decision.severity_changed:
                self._on_severity(t, decision.severity, decision.channel)
            for ev in decision.events:
                self.outputs.event(t, ev.pop("type"), **ev)
            if adapter is not None and self.link.state is LinkState.CONNECTED:
                for action in decision.actions:
                    self.outputs.event(t, "strategy", strategy=type(action).__name__,
                                       **_action_fields(action)) if decision.log_action(action) else None
                    adapter.apply(action, t, now)
        if adapter is not None and self.link.state is LinkState.CONNECTED:
            adapter.stream(t, now)
        if self.outputs.trace is not None:
            self.outputs.trace.write(self._trace_row(s, est))

    def _on_severity(self, t: int, level: int, channel: str) -> None:
        old = self._severity
        self._severity, self._severity_channel = level, channel
        name = SEVERITY_NAMES[level]
        self.outputs.event(t, "severity", level=name, channel=channel, previous=SEVERITY_NAMES[old])
        self._statustext(t, _STATUSTEXT_SEVERITY[level], f"FTC: severity {name} ({channel})")

    def _statustext(self, t: int, severity: int, text: str) -> None:
        self.outputs.event(t, "statustext", severity=severity, text=text)
        self.link.send(mavftc.MAVLink_statustext_message(severity, text.encode()[:50]))

    # -- link events and messages ----------------------------------------------------------
    def _on_link_event(self, ev: LinkEvent) -> None:
        if ev.kind == "link":
            self.outputs.event(ev.t_boot_ms, "link", **ev.detail)
            state = ev.detail["state"]
            if state == "lost":
                if self.adapter is not None:
                    self.adapter.on_link_lost()
            elif state in ("connected", "reconnected"):
                # Observers re-initialise from the first sample after the silence (f̂ kept):
                # integrating across a hole would read the missing motion as a fault.
                self._reinit_pending = state == "reconnected"
                if self.adapter is None and self.link.autopilot is not None:
                    self.adapter = choose_adapter(self.cfg.adapter, self.link.autopilot, self.link)
                    caps = self.adapter.capabilities
                    self.outputs.event(ev.t_boot_ms, "capabilities", adapter=self.adapter.name,
                                       capabilities=capability_names(caps), bits=caps,
                                       autopilot=self.link.autopilot.autopilot,
                                       sends=self.link.can_send)
                    if self.decider is not None and hasattr(self.decider, "set_capabilities"):
                        self.decider.set_capabilities(caps)
        elif ev.kind == "reboot":
            self.outputs.event(ev.t_boot_ms, "reboot", **ev.detail)
            self.observers.reset()
        else:
            self.outputs.event(ev.t_boot_ms, ev.kind, **ev.detail)

    def _on_message(self, msg: Any) -> None:
        if msg.get_type() == "STATUSTEXT" and self.link.autopilot is not None \
                and msg.get_srcSystem() == self.link.autopilot.system_id:
            text = msg.text if isinstance(msg.text, str) else bytes(msg.text).decode(errors="replace")
            self.outputs.event(self.link.t_boot_ms, "statustext", severity=int(msg.severity),
                               text=text.rstrip("\0"),
                               source="autopilot")

    def _drain_commands(self) -> None:
        evs: list[CommandEvent] = self.link.commands.pop_events()
        t = self.link.t_boot_ms
        for e in evs:
            params = [p if math.isfinite(p) else None for p in e.params]
            if e.kind == "command":
                self.outputs.event(t, "command", name=e.name, command=e.command_id, params=params,
                                   attempt=e.attempt, sent=self.link.can_send)
            else:
                result = e.result.value if e.result is not None else CommandOutcome.NO_ACK.value
                self.outputs.event(t, "ack", name=e.name, command=e.command_id, result=result,
                                   attempts=e.attempt)
                if self.decider is not None and hasattr(self.decider, "on_ack") and e.result is not None:
                    self.decider.on_ack(e.command_id, e.result, self._t_ms)

    # -- status out ------------------------------------------------------------------------
    def _maybe_status(self) -> None:
        now = self.link.now_s
        if now < self._next_status_s or self.cfg.status_rate_hz <= 0.0:
            return
        self._next_status_s = now + 1.0 / self.cfg.status_rate_hz
        if not self.link.can_send or self.link.state is not LinkState.CONNECTED:
            return
        est = self._last_estimate
        n = min(self.profile.n_rotors, 8)
        f = est.f_hat if est is not None else (0.0, 0.0, 0.0, 0.0)
        rotor = list(est.rotor_omega_sq_offset[:n]) if est is not None else [0.0] * n
        iso = est.isolation.rotor if est is not None and est.isolation is not None else 0
        st = self.adapter.status if self.adapter is not None else AdapterStatus()
        caps = self.adapter.capabilities if self.adapter is not None else MONITOR_CAPABILITIES
        self.link.send(mavftc.MAVLink_ftc_status_message(
            self._t_ms & 0xFFFFFFFF, self._severity, st.strategy,
            _CHANNEL_ENUM.get(self._severity_channel, mavftc.MAVFTC_CHANNEL_NONE), iso, st.parking_phase,
            int(est.any_detected) if est is not None else 0, caps, list(f),
            residual_norm(est) if est is not None else 0.0, n, rotor + [0.0] * (8 - n),
        ))

    def _trace_row(self, s: Sample, est: Estimate) -> list[Any]:
        st = self.adapter.status if self.adapter is not None else AdapterStatus()
        return [s.t_boot_ms, s.t_boot_ms / 1000.0, *est.residuals, residual_norm(est), int(est.any_detected),
                *est.f_hat, *est.rotor_omega_sq_offset, *est.effectiveness,
                est.isolation.rotor if est.isolation is not None else 0,
                SEVERITY_NAMES[self._severity], _STRATEGY_NAMES.get(st.strategy, str(st.strategy)),
                _PARKING_NAMES.get(st.parking_phase, str(st.parking_phase))]


def residual_norm(est: Estimate) -> float:
    """Residuals weighted by their thresholds: ≥ 1 means some channel is over its threshold."""
    acc = 0.0
    for r, th in zip(est.residuals, est.thresholds, strict=True):
        if th > 0.0:
            acc = max(acc, abs(r) / th)
    return acc


def _action_fields(action: Any) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k in getattr(action, "__dataclass_fields__", {}):
        v = getattr(action, k)
        out[k] = list(v) if isinstance(v, tuple) else v
    return out


def make_decider(profile: VehicleProfile, bounds: Path | None) -> Any:
    """Severity classifier + supervisor (None until they exist)."""
    return None
