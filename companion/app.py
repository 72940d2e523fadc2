"""The companion application: link → observers → severity → supervisor → adapter, plus outputs.

Owns: the wiring and the per-sample loop (each round waits for input until the next thing due,
:meth:`Companion.next_due_s`); starting the adapter and the motor-model reading of
the plugin the link chose (:mod:`companion.adapters.registry`, ``--adapter``); link-loss
handling (observers frozen while lost and re-initialised on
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
    UINT32_MASK,
    Adapter,
    AutopilotIdentity,
    CommandEvent,
    CommandOutcome,
    array_length,
    capability_names,
)
from companion.adapters.monitor import MONITOR_CAPABILITIES
from companion.adapters.plugin import AutopilotPlugin
from companion.adapters.registry import PluginChooser
from companion.adapters.sitl import compensation_state_valid
from companion.autopilot_params import MotorModel, ParamCollector, ParamMismatch
from companion.bounds import BoundsFile, FtcSettings, SeverityTable, load_bounds, settings_from_file
from companion.calibration import HoverCalibrationConfig, ThrustCalibration, ThrustScaleCalibrator
from companion.link import Link, LinkConfig, LinkEvent, LinkState
from companion.link.records import DEFAULT_REORDER_WINDOW_MS, MS_PER_S
from companion.mavlink.dialect import mavftc
from companion.model.config import ConfigError
from companion.model.vehicle import VehicleProfile
from companion.observers import CHANNELS, Estimate, ObserverConfig, preload_discretisation
from companion.outputs import Outputs
from companion.samples import CommandAck, Sample
from companion.severity import Channel, LevelBounds
from companion.supervisor import (
    Compensate,
    Decision,
    FtcCore,
    IsolationEvent,
    ParkingEvent,
    SetStrategy,
    SeverityEvent,
    Strategy,
)
from companion.telemetry.publish import NullTelemetry, TelemetryPublisher, ZenohOptions, open_telemetry
from companion.telemetry_queue import QueuedTelemetry

#: While calibrating (observers frozen), motion beyond these ends the calibration at once.
CALIBRATION_ABORT_TILT_RAD = 0.5
CALIBRATION_ABORT_RATE_RAD_S = 1.5

#: Live links: the motor parameters still missing this long after start are asked for once more.
PARAM_RETRY_S = 5.0

SEVERITY_NAMES = ("NA", "PFTA", "AFTA", "PARKING", "ROTOR_LOST")
#: FTC_STATUS.rotor_fault_estimate holds this many rotors
FTC_STATUS_ROTORS = array_length(mavftc.MAVLink_ftc_status_message, "rotor_fault_estimate")
#: Zenoh status refresh period [s] (the status queryable answers the last snapshot between)
ZENOH_STATUS_PERIOD_S = 1.0
#: The autopilot's STATUSTEXT into the events file: a burst of this many, then this rate (link
#: clock); the rest is counted (``statustext_suppressed``), so a flood cannot fill the file.
STATUSTEXT_BURST = 20
STATUSTEXT_RATE_HZ = 2.0
#: PARAM_VALUE types whose value is a float (a non-finite one is invalid)
_FLOAT_PARAM_TYPES = (mavftc.MAV_PARAM_TYPE_REAL32, mavftc.MAV_PARAM_TYPE_REAL64)
#: ``run()``'s reason when the link was lost with ``on_link_lost="exit"``
LINK_LOST_REASON = "link_lost"
#: The longest the live loop waits for input when nothing is due sooner [s]: how late a stop()
#: from a signal handler (a select resumes after the handler) or ``should_stop`` is noticed.
MAX_WAIT_S = 0.25
_STATUSTEXT_SEVERITY = (mavftc.MAV_SEVERITY_INFO, mavftc.MAV_SEVERITY_NOTICE,
                        mavftc.MAV_SEVERITY_WARNING, mavftc.MAV_SEVERITY_CRITICAL, mavftc.MAV_SEVERITY_ALERT)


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
    adapter: str = "auto"  # auto | sitl | none (companion.adapters.registry.ADAPTER_CHOICES)
    status_rate_hz: float = 5.0
    #: Stop after this long on the link's clock (None: until EOF / signal).
    duration_s: float | None = None
    stream_rate_hz: float = 100.0
    #: Zenoh telemetry (``companion.telemetry.publish``); None: none. ``name`` is the vehicle's key chunk.
    zenoh: ZenohOptions | None = None
    name: str = "v1"
    #: Thrust-scale calibration from the first steady hover (companion.calibration): observers
    #: frozen from lift-off until it is accepted or ``calibration_timeout_s`` of flight pass.
    #: Off by default (see docs/real_autopilots.md "Thrust scale").
    calibrate_thrust: bool = False
    calibration_timeout_s: float = 30.0
    #: Hover segment length judged by the calibration (it closes the segment at this length).
    calibration_segment_s: float = 5.0
    #: MAVLink 2 signing key (companion.mavlink.signing.load_key); its repr hides it. None: off.
    signing_key: bytes | None = None
    #: Take the autopilot's ids only from the source address of its first HEARTBEAT.
    bind_source: bool = False
    #: Reorder window [ms] (None: the link's default, DEFAULT_REORDER_WINDOW_MS).
    reorder_window_ms: int | None = None
    #: "wait" (keep waiting for the autopilot) or "exit" (stop, reason LINK_LOST_REASON).
    on_link_lost: str = "wait"


#: Without a bounds file for the profile: the paper's Table 1 on thrust (±3 / ±6 / ±10 N),
#: capped at what the airframe can tolerate, and the bounds module's defaults elsewhere.
TABLE1_THRUST_N = LevelBounds(3.0, 6.0, 10.0)


def load_settings(profile: VehicleProfile, bounds: Path | None) -> FtcSettings:
    """``--bounds`` if given, else the profile's shipped bounds file, else Table 1 (capped)."""
    if bounds is not None:
        return load_bounds(bounds, profile)
    try:
        return load_bounds(profile.name, profile)
    except ConfigError as exc:
        if exc.field != "bounds":
            raise
    bf = BoundsFile(severity=SeverityTable(thrust_n=TABLE1_THRUST_N), profile=profile.name,
                    description="paper Table 1 (no bounds file shipped for this profile)")
    return settings_from_file(bf, profile, "table1-default")


def _event_fields(ev: Any) -> dict[str, Any]:
    return {k: getattr(ev, k) for k in ev.__dataclass_fields__ if k not in ("t_boot_ms", "type")}


class Companion:
    """One companion run over one link. ``run()`` until EOF, ``stop()`` or ``duration_s``."""

    def __init__(self, cfg: AppConfig, profile: VehicleProfile, *, link: Link | None = None,
                 settings: FtcSettings | None = None) -> None:
        self.cfg = cfg
        self.profile = profile
        self.settings = settings or load_settings(profile, cfg.bounds)
        self.outputs = Outputs(cfg.events, cfg.trace, cfg.tlog, channels=CHANNELS, n_rotors=profile.n_rotors)
        self.link = link or Link(
            cfg.master, profile,
            LinkConfig(source_system=cfg.sysid, dry_run=cfg.dry_run, stream_rate_hz=cfg.stream_rate_hz,
                       contact=self.settings.observer.contact, signing_key=cfg.signing_key,
                       bind_source=cfg.bind_source,
                       reorder_window_ms=(DEFAULT_REORDER_WINDOW_MS if cfg.reorder_window_ms is None
                                          else cfg.reorder_window_ms)),
            # the tlog's writer itself, per packet (none without --tlog: nothing copied for it)
            on_message=self.outputs.tlog.write if self.outputs.tlog is not None else None,
            on_packets=self.outputs.tlog.write_packets if self.outputs.tlog is not None else None,
            on_records=self.outputs.tlog,
        )
        self.plugins = PluginChooser(cfg.adapter)
        self.link.use_plugins(self.plugins)
        self.core = FtcCore(profile, self.settings)
        if not self.link.replay:
            preload_discretisation()  # a live loop never stalls for the import
        # Telemetry never stops the vehicle: open_telemetry degrades to a null publisher, and a
        # live one publishes on its own thread (the loop never waits on zenoh).
        self.telemetry: TelemetryPublisher = NullTelemetry(cfg.name)
        if cfg.zenoh is not None:
            tel = open_telemetry(cfg.name, cfg.zenoh)
            self.telemetry = QueuedTelemetry(tel) if tel.enabled else tel
        self._status: dict[str, Any] = {}
        self._next_zenoh_status_s = -math.inf
        if self.telemetry.enabled:
            self.outputs.on_event = self.telemetry.publish_event
        self.adapter: Adapter | None = None
        #: the adapter's per-sample view of the estimate, if it takes one (ArduPilot's script mix)
        self._adapter_on_estimate: Callable[[Estimate, ObserverConfig], None] | None = None
        self._notes_seen = 0
        # The autopilot's own motor model from its PARAM_VALUEs (live or in a tlog), by its plugin.
        self._params: ParamCollector | None = None
        self._params_plugin: AutopilotPlugin | None = None
        self._motor_model: MotorModel | None = None
        self._param_retry_at_s: float | None = None
        self._motor_model_unreported = False
        # Thrust-scale calibration (None: off, or finished)
        self._calibrator: ThrustScaleCalibrator | None = None
        self._cal_air_since_s: float | None = None
        self.thrust_calibration: ThrustCalibration | None = None
        self._stop = False
        self._last_estimate: Estimate | None = None
        self._severity = 0
        self._severity_channel = int(Channel.NONE)
        self._next_status_s = -math.inf
        self._start_s: float | None = None
        self.samples = 0
        self.sample_work_s: list[float] = []  # per-sample processing time, when measuring
        self.measure = False
        #: FTC_COMPENSATION_STATE of a compensation in force when we started, not yet taken over
        self._resume_msg: Any = None
        self._resume_decided = False
        self._statustext_tokens = float(STATUSTEXT_BURST)
        self._statustext_at_s: float | None = None
        self.statustext_suppressed = 0
        self._statustext_suppressed_unreported = 0
        self._status = self.status_snapshot()  # answered by the status queryable until the 1 Hz refresh
        self.telemetry.set_status_provider(lambda: self._status)
        #: The companion's own schedule (:meth:`_reschedule`): when a round's timed tail must next
        #: look, and when the loop must wake for the companion's sake
        self._tail_due_s = -math.inf
        self._own_due_s = -math.inf
        self._reschedule()
        extra: dict[str, Any] = {}
        if cfg.signing_key is not None:
            extra["signing"] = True  # that it is on; the key itself never leaves the link
        if cfg.bind_source:
            extra["bind_source"] = True
        self.outputs.event(0, "start", vehicle=profile.name, master=cfg.master, dry_run=cfg.dry_run,
                           replay=self.link.replay, bounds=self.settings.source,
                           caps_applied=list(self.settings.caps_applied), **extra)

    # -- loop ----------------------------------------------------------------------------
    def stop(self) -> None:
        self._stop = True

    def run(self, should_stop: Callable[[], bool] | None = None) -> str:
        """Run until EOF (replay), stop(), ``should_stop()`` or the duration; returns why."""
        reason = "stopped"
        link = self.link
        replay = link.replay
        duration_s = self.cfg.duration_s
        exit_when_lost = self.cfg.on_link_lost == "exit"
        step, wait_s = self.step, self.wait_s
        try:
            while True:
                if self._stop or (should_stop is not None and should_stop()):
                    break
                if link.eof:
                    reason = "eof"
                    break
                if duration_s is not None:
                    now = link.now_s
                    if self._start_s is None:
                        # A replay's clock is its records' stamps: it starts at the first record
                        # (before one is read it reads 0).
                        self._start_s = link.first_record_s if replay else now
                        self._reschedule()
                    elif now - self._start_s >= duration_s:
                        reason = "duration"
                        break
                step(0.0 if replay else wait_s())
                if exit_when_lost and link.state is LinkState.LOST:
                    reason = LINK_LOST_REASON
                    break
        finally:
            self.close(reason)
        return reason

    def next_due_s(self) -> float:
        """When (link clock) the companion must next act without input: the link's schedule
        (:meth:`~companion.link.Link.next_due_s`), FTC_STATUS, the zenoh status, the motor
        parameters' retry, the end of ``duration_s``."""
        due = self.link.next_due_s()
        own = self._own_due_s
        return own if own < due else due

    def _reschedule(self) -> None:
        """The companion's own schedule as two numbers, recomputed where one of their inputs
        changes (a round's timed tail, a link event, the run's start) so that a steady round
        compares once instead of asking each part: ``_tail_due_s``, the earliest a round's tail
        (the parameters' retry, the zenoh status, FTC_STATUS, the flush) has something to do;
        ``_own_due_s``, the earliest the loop must wake for the companion's sake (the same
        without the flush, FTC_STATUS only on a connected link that sends, and the end of
        ``duration_s``)."""
        at = self._param_retry_at_s
        own = math.inf if at is None else at
        if self.telemetry.enabled and self._next_zenoh_status_s < own:
            own = self._next_zenoh_status_s
        status = self._next_status_s if self.cfg.status_rate_hz > 0.0 else math.inf
        tail = min(own, status, self.outputs.next_flush_s)
        if self.link.can_send and self.link.state is LinkState.CONNECTED and status < own:
            own = status
        duration_s = self.cfg.duration_s
        if duration_s is not None and self._start_s is not None:
            own = min(own, self._start_s + duration_s)
        self._tail_due_s = tail
        self._own_due_s = own

    def wait_s(self) -> float:
        """How long the live loop may wait for input: until :meth:`next_due_s`, at most
        :data:`MAX_WAIT_S`."""
        left_s = self.next_due_s() - self.link.now_s
        # min(MAX_WAIT_S, max(0.0, left_s)) without the two calls (per round)
        return MAX_WAIT_S if left_s > MAX_WAIT_S else left_s if left_s > 0.0 else 0.0

    def step(self, timeout_s: float = 0.02) -> None:
        """One round: wait up to ``timeout_s`` for input, handle it, run what is due."""
        r = self.link.poll(max_messages=500, timeout_s=timeout_s)
        for ev in r.events:
            self._on_link_event(ev)
        for msg in r.messages:
            self._on_message(msg)
        if self._resume_msg is not None and self.adapter is not None:
            self._resume(self._resume_msg)
        measure = self.measure
        for s in r.samples:
            if measure:
                t0 = time.perf_counter()
                self.process(s)
                self.sample_work_s.append(time.perf_counter() - t0)
            else:
                self.process(s)
        self._drain_commands()
        if self.link.now_s >= self._tail_due_s:
            self._retry_params()
            self._maybe_status()
            self.outputs.tick(self.link.now_s)
            self._reschedule()

    def close(self, reason: str = "stopped") -> None:
        st = self.link.stats
        self.outputs.event(self.link.t_boot_ms, "stop", reason=reason, samples=st.samples,
                           dropped={"duplicate": st.duplicate, "out_of_order": st.out_of_order,
                                    "late": st.late, "non_finite": st.non_finite,
                                    "incomplete": st.incomplete, "while_lost": st.while_lost},
                           gaps=st.gaps, messages_in=st.messages_in, messages_out=st.messages_out,
                           link=self.link.state.value, **self._input_counts(stop=True))
        self.outputs.flush()
        self.outputs.close()
        self.telemetry.close()
        self.link.close()

    def _input_counts(self, stop: bool = False) -> dict[str, Any]:
        """What the link refused or repaired beyond the sample drops: {"input": {...}} when any
        of it happened or signing is on (a clean unsigned run's events stay as they are)."""
        st = self.link.stats
        counts: dict[str, Any] = {"reordered": st.reordered, "foreign_source": st.foreign_source,
                                  "invalid_field": st.invalid_field,
                                  "invalid_heartbeat": st.invalid_heartbeat,
                                  "statustext_suppressed": self.statustext_suppressed}
        verifier = self.link.verifier
        if verifier is not None:
            counts["signing"] = verifier.stats.as_dict()
        elif not any(counts.values()) and stop:
            return {}
        return {"input": counts}

    # -- per sample ------------------------------------------------------------------------
    def process(self, s: Sample) -> None:
        """One sample through observers → classifier → supervisor → adapter (and the trace)."""
        self.samples += 1
        if self._motor_model_unreported:
            self._report_motor_model()
        # Nothing decided on a live link before the autopilot's plugin is chosen, nor while its
        # adapter asks what the autopilot already flies with (a compensation in force)
        adapter = self.adapter
        freeze = (self._calibrator is not None and self._calibrating(s)) or (
            self.link.can_send if adapter is None else getattr(adapter, "holds_decisions", False))
        est, sev, decision = self.core.step(s, freeze=freeze)
        self._last_estimate = est
        tel = self.telemetry
        if sev.changed:
            self._severity, self._severity_channel = int(sev.level), int(sev.channel)
        if decision.events or decision.actions:  # (most samples have neither: no call)
            self._apply(decision, s.t_boot_ms)
        if sev.changed:
            tel.publish_severity(s.t_boot_ms, sev.level.name, int(sev.channel), decision.strategy.name)
        trace = self.outputs.trace
        publish = tel.enabled
        if trace is not None or publish:
            norm = residual_norm(est)  # for the telemetry and the trace: computed once per sample
            if publish:
                tel.publish_estimate(s.t_boot_ms, est.f_hat, est.rotor_omega_sq_offset, norm)
            if trace is not None:
                trace.write(self._trace_row(s, est, norm))
        adapter = self.adapter
        if adapter is not None and self.link.state is LinkState.CONNECTED:
            if self._adapter_on_estimate is not None:
                self._adapter_on_estimate(est, self.settings.observer)
            adapter.stream(s.t_boot_ms, self.link.now_s)

    # -- thrust-scale calibration ------------------------------------------------------------
    def _start_calibration(self) -> None:
        cfg = HoverCalibrationConfig(min_segment_s=min(HoverCalibrationConfig.min_segment_s,
                                                        self.cfg.calibration_segment_s),
                                     max_segment_s=self.cfg.calibration_segment_s)
        self._calibrator = ThrustScaleCalibrator(self.profile, cfg)
        self.outputs.event(self.link.t_boot_ms, "calibration", state="started", scale=1.0, segment_s=0.0,
                           residual_std=None, accepted=False, timeout_s=self.cfg.calibration_timeout_s)

    def _calibrating(self, s: Sample) -> bool:
        """True while the observers must stay frozen: airborne and no accepted calibration yet.

        Nothing is detected while frozen, so no fault can be absorbed by a detection racing the
        calibration; the calibrator itself refuses unsteady or asymmetric hovers (a rotor the
        autopilot is compensating), and gives up after ``calibration_timeout_s`` of flight.
        """
        cal = self._calibrator
        assert cal is not None
        if s.on_ground or s.armed is False:
            return True  # the observers are frozen on the ground anyway
        if self._cal_air_since_s is None:
            self._cal_air_since_s = s.t_s
        r = cal.update(s)
        if r is not None:
            state = "accepted" if r.accepted else "rejected"
            self.outputs.event(s.t_boot_ms, "calibration", state=state, **r.as_event())
            if r.accepted:
                self._finish_calibration(s, r)
                return False
        tilt = max(abs(s.euler_rad[0]), abs(s.euler_rad[1]))
        rate = max(abs(w) for w in s.rates_rad_s)
        if tilt > CALIBRATION_ABORT_TILT_RAD or rate > CALIBRATION_ABORT_RATE_RAD_S:
            # Violent motion is no calibration matter: un-freeze at once (PX4 m1_off flips
            # before any steady hover) so the observers see the fault.
            self._finish_calibration(s, None, f"tilt {math.degrees(tilt):.0f} deg / rate {rate:.2f} rad/s "
                                              "before a steady hover: given up, profile scale used")
            return False
        if s.t_s - self._cal_air_since_s > self.cfg.calibration_timeout_s:
            self._finish_calibration(s, None, f"no steady hover within {self.cfg.calibration_timeout_s:g} s "
                                              "of flight: the profile's thrust scale is used")
            return False
        return True

    def _finish_calibration(self, s: Sample, r: ThrustCalibration | None, why: str = "") -> None:
        self._calibrator = None
        self.thrust_calibration = r
        if r is None:
            self.outputs.event(s.t_boot_ms, "calibration", state="gave_up", scale=1.0, segment_s=0.0,
                               residual_std=None, accepted=False, reason=why)
            return
        self.link.set_thrust_scale(r.scale)
        self.outputs.event(s.t_boot_ms, "calibration", state="applied", scale=round(r.scale, 5),
                           segment_s=round(r.segment_s, 3), residual_std=round(r.residual_std, 6),
                           accepted=True)

    # -- the autopilot's motor model (PARAM_VALUE) -------------------------------------------
    def _start_params(self, plugin: AutopilotPlugin) -> None:
        if not plugin.motor_params or plugin.motor_model is None:
            return  # e.g. the project's SITL: its PWM map is the profile's by construction
        self._params_plugin = plugin
        self._params = ParamCollector(plugin.motor_params, bytewise=plugin.params_bytewise)
        if self.link.can_send:
            self._param_retry_at_s = self.link.now_s + PARAM_RETRY_S

    def _on_param_value(self, msg: Any) -> None:
        params = self._params
        if params is None:
            return
        if int(msg.param_type) in _FLOAT_PARAM_TYPES and not math.isfinite(float(msg.param_value)):
            # an integer parameter sent bytewise (PX4) may read as a NaN float: only real ones count
            self.link.stats.invalid_field += 1
            return
        pid = msg.param_id if isinstance(msg.param_id, str) else bytes(msg.param_id).decode(errors="replace")
        old = params.values.get(pid.rstrip("\0"))
        if not params.feed(pid, float(msg.param_value), int(msg.param_type)) \
                or params.values.get(pid.rstrip("\0")) == old:
            return
        t = self.link.t_boot_ms
        plugin = self._params_plugin
        assert plugin is not None and plugin.motor_model is not None
        try:
            model = plugin.motor_model(params.values, self.profile)
        except ParamMismatch as exc:
            self.outputs.event(t, "motor_model", autopilot=plugin.name, sources={},
                               error=str(exc), params=dict(params.values))
            self._statustext(t, mavftc.MAV_SEVERITY_CRITICAL, f"FTC: profile mismatch: {exc}"[:50])
            return
        prev = self._motor_model
        if prev is not None and prev.pwm == model.pwm and prev.sources == model.sources \
                and prev.frame == model.frame:
            return
        self._motor_model = model
        self.link.set_pwm_map(model.pwm)
        # One event once the set is complete; a partial set is reported when a sample first uses it.
        self._motor_model_unreported = True
        if not params.missing(params.names_in_order):
            self._report_motor_model()

    def _report_motor_model(self) -> None:
        self._motor_model_unreported = False
        model, params, plugin = self._motor_model, self._params, self._params_plugin
        if model is None or params is None or plugin is None:
            return
        ev = model.as_event()
        for k in ("min_us", "max_us", "spin_min", "spin_max", "thrust_expo"):
            ev[k] = round(float(ev[k]), 6)  # type: ignore[arg-type]
        self.outputs.event(self.link.t_boot_ms, "motor_model", autopilot=plugin.name, **ev,
                           params={k: round(v, 6) for k, v in params.values.items()},
                           missing=params.missing(params.names_in_order))

    def _retry_params(self) -> None:
        """Live: ask once more for the motor parameters still missing a few seconds after start."""
        at = self._param_retry_at_s
        if at is None or self.link.now_s < at or self._params is None:
            return
        self._param_retry_at_s = None
        missing = self._params.missing(self._params.names_in_order)
        request = getattr(self.adapter, "request_params", None)
        if missing and request is not None:
            request(missing)

    def _apply(self, d: Decision, t: int) -> None:
        for ev in d.events:
            fields = _event_fields(ev)
            if isinstance(ev, IsolationEvent) and self._last_estimate is not None:
                fields["effectiveness"] = self._last_estimate.effectiveness[ev.rotor - 1]
            self.outputs.event(ev.t_boot_ms, ev.type, **fields)
            if isinstance(ev, SeverityEvent):
                level = SEVERITY_NAMES.index(ev.level)
                rotor = f" rotor {ev.rotor}" if ev.rotor else ""
                self._statustext(ev.t_boot_ms, _STATUSTEXT_SEVERITY[level],
                                 f"FTC: {ev.level} ({ev.channel}{rotor})")
            elif isinstance(ev, ParkingEvent):
                self._statustext(ev.t_boot_ms, mavftc.MAV_SEVERITY_WARNING, f"FTC parking: {ev.phase}")
        adapter = self.adapter
        if adapter is None or self.link.state is not LinkState.CONNECTED:
            return  # no commands on stale data (FtcCore also freezes while the link is lost)
        now = self.link.now_s
        for action in d.actions:
            if not isinstance(action, Compensate):
                self.outputs.event(t, "action", name=type(action).__name__.lower(),
                                   **{k: (list(v) if isinstance(v, tuple) else
                                          v.name if hasattr(v, "name") else v)
                                      for k, v in _event_fields(action).items()})
            adapter.apply(action, t, now)

    def _statustext(self, t: int, severity: int, text: str) -> None:
        self.outputs.event(t, "statustext", severity=severity, text=text, source="companion")
        self.link.send(mavftc.MAVLink_statustext_message(severity, text.encode()[:50]))

    # -- link events and messages ----------------------------------------------------------
    def _on_link_event(self, ev: LinkEvent) -> None:
        if ev.kind == "link":
            self.outputs.event(ev.t_boot_ms, "link", **ev.detail)
            state = ev.detail["state"]
            if state == "lost":
                # Observers frozen, supervisor silent until the autopilot is heard again.
                self.core.link_lost()
                if self.adapter is not None:
                    self.adapter.on_link_lost()
            elif state == "reconnected":
                # Re-initialise from the first sample after the silence (f̂ kept): integrating
                # across the hole would read the missing motion as a fault.
                self.core.link_restored()
        elif ev.kind == "plugin":
            # The link chose the autopilot's plugin (once): start what it says to the autopilot.
            ap, plugin = self.link.autopilot, self.link.plugin
            assert ap is not None and plugin is not None
            self._start_plugin(ev.t_boot_ms, ap, plugin)
        elif ev.kind == "reboot":
            self.outputs.event(ev.t_boot_ms, "reboot", **ev.detail)
            self.core.observers.reset()
        else:
            self.outputs.event(ev.t_boot_ms, ev.kind, **ev.detail)
        self._reschedule()  # the link's state, or the plugin's parameter retry

    def _start_plugin(self, t_boot_ms: int, ap: AutopilotIdentity, plugin: AutopilotPlugin) -> None:
        self.adapter = self.plugins.adapter(plugin, ap, self.link, not self.link.can_send)
        self._adapter_on_estimate = getattr(self.adapter, "on_estimate", None)
        self._start_params(plugin)
        if self.cfg.calibrate_thrust:
            self._start_calibration()
        caps = self.adapter.capabilities
        self.outputs.event(t_boot_ms, "capabilities", adapter=self.adapter.name,
                           capabilities=capability_names(caps), bits=caps, autopilot=ap.autopilot,
                           sends=self.link.can_send)

    def _on_message(self, msg: Any) -> None:
        hear = getattr(self.adapter, "on_message", None)  # a plugin that listens (ArduPilot's script)
        if hear is not None:
            hear(msg)
        if msg.get_type() == "PARAM_VALUE":
            self._on_param_value(msg)
            return
        if msg.get_type() == "FTC_COMPENSATION_STATE":
            self._on_compensation_state(msg)
            return
        if msg.get_type() == "STATUSTEXT" and self.link.autopilot is not None \
                and msg.get_srcSystem() == self.link.autopilot.system_id:
            if not self._statustext_allowed():
                return
            text = msg.text if isinstance(msg.text, str) else bytes(msg.text).decode(errors="replace")
            extra: dict[str, Any] = {}
            if self._statustext_suppressed_unreported:
                extra["suppressed_before"] = self._statustext_suppressed_unreported
                self._statustext_suppressed_unreported = 0
            self.outputs.event(self.link.t_boot_ms, "statustext", severity=int(msg.severity),
                               text=text.rstrip("\0"), source="autopilot", **extra)

    def _on_compensation_state(self, msg: Any) -> None:
        """The compensation the autopilot applies. Taken over once, if it is in force when the
        companion has decided nothing yet (a restarted companion); otherwise only checked."""
        if self._resume_decided:
            return
        if not compensation_state_valid(msg, self.profile.n_rotors):
            self.link.stats.invalid_field += 1
            return
        if self.core.supervisor.strategy is not Strategy.NONE or self._severity != 0:
            self._resume_decided = True  # we decide ourselves already
            return
        if Strategy(int(msg.strategy)) is Strategy.NONE:
            return  # nothing in force yet: keep looking until we decide something
        self._resume_msg = msg

    def _resume(self, msg: Any) -> None:
        self._resume_msg = None
        self._resume_decided = True
        strategy = Strategy(int(msg.strategy))
        n = self.profile.n_rotors
        eff = [float(v) for v in msg.rotor_effectiveness[:min(int(msg.rotor_count), n)]]
        eff += [1.0] * (n - len(eff))
        o = [float(v) for v in msg.u_offset]
        u = (o[0], o[1], o[2], o[3])
        t = self.link.t_boot_ms
        f_hat = self.core.resume(t, strategy, u, eff, self.profile.hover_omega_sq_rad2_s2)
        sev = self.core.classifier
        self._severity = int(getattr(sev, "level", 0))
        self._severity_channel = int(getattr(sev, "channel", 0))
        self.outputs.event(t, "resume", strategy=strategy.name, u_offset=list(u), effectiveness=eff,
                           f_hat=[round(v, 6) for v in f_hat], source_system=int(msg.source_system),
                           source_component=int(msg.source_component))
        adapter = self.adapter
        assert adapter is not None
        now = self.link.now_s
        # what is in force first, then the strategy: the first stream repeats it, never zeros
        adapter.apply(Compensate(u, tuple(eff), strategy), t, now)
        adapter.apply(SetStrategy(0, strategy), t, now)

    def _statustext_allowed(self) -> bool:
        """Token bucket on the link clock: STATUSTEXT_BURST, refilled at STATUSTEXT_RATE_HZ."""
        now = self.link.now_s
        last = self._statustext_at_s
        self._statustext_at_s = now
        if last is not None and now > last:
            self._statustext_tokens = min(float(STATUSTEXT_BURST),
                                          self._statustext_tokens + (now - last) * STATUSTEXT_RATE_HZ)
        if self._statustext_tokens >= 1.0:
            self._statustext_tokens -= 1.0
            return True
        self.statustext_suppressed += 1
        self._statustext_suppressed_unreported += 1
        return False

    def _drain_commands(self) -> None:
        evs: list[CommandEvent] = self.link.commands.pop_events()
        adapter = self.adapter
        if not evs and adapter is None:
            return
        t = self.link.t_boot_ms
        for e in evs:
            params = [p if math.isfinite(p) else None for p in e.params]
            if e.kind == "command":
                self.outputs.event(t, "command", name=e.name, command=e.command_id, params=params,
                                   confirmation=e.attempt, sent=self.link.can_send)
            else:
                result = e.result.value if e.result is not None else CommandOutcome.NO_ACK.value
                self.outputs.event(t, "ack", name=e.name, command=e.command_id, result=result,
                                   attempts=e.attempt)
        if adapter is None:
            return
        notes = adapter.status.notes
        if len(notes) > self._notes_seen:
            for text in notes[self._notes_seen:]:
                self.outputs.event(t, "adapter", adapter=adapter.name, text=text)
            self._notes_seen = len(notes)
        acks: list[CommandAck] = adapter.pop_acks()
        for ack in acks:
            d = self.core.on_ack(ack)
            self._apply(d, t)

    # -- status out ------------------------------------------------------------------------
    def _zenoh_status(self, now: float) -> None:
        if now < self._next_zenoh_status_s:
            return
        self._next_zenoh_status_s = now + ZENOH_STATUS_PERIOD_S
        # replaced, never mutated: the provider runs on a zenoh thread and returns this snapshot
        self._status = self.status_snapshot()
        self.telemetry.publish_status(self._status)

    def status_snapshot(self) -> dict[str, Any]:
        """The companion's status now (link, severity, strategy, capabilities, config summary)."""
        sup = self.core.supervisor
        caps = self.adapter.capabilities if self.adapter is not None else MONITOR_CAPABILITIES
        st = self.link.stats
        mm = self._motor_model
        return {
            "link": {"state": self.link.state.value, "master": self.cfg.master, "samples": st.samples,
                     "gaps": st.gaps, "dropped": st.dropped_samples, **self._input_counts()},
            "severity": SEVERITY_NAMES[self._severity], "strategy": sup.strategy.name,
            "parking_phase": sup.phase.name, "capabilities": capability_names(caps),
            "config": {"vehicle": self.profile.name, "bounds": self.settings.source,
                       "adapter": self.adapter.name if self.adapter is not None else None,
                       "dry_run": self.cfg.dry_run, "thrust_scale": self.link.thrust_scale,
                       "calibrating": self._calibrator is not None,
                       "motor_model": dict(mm.sources) if mm is not None else None},
            "t_boot_ms": self.link.t_boot_ms,
        }

    def _maybe_status(self) -> None:
        now = self.link.now_s
        if self.telemetry.enabled:
            self._zenoh_status(now)
        if now < self._next_status_s or self.cfg.status_rate_hz <= 0.0:
            return
        self._next_status_s = now + 1.0 / self.cfg.status_rate_hz
        if not self.link.can_send or self.link.state is not LinkState.CONNECTED:
            return
        est = self._last_estimate
        n = min(self.profile.n_rotors, FTC_STATUS_ROTORS)
        f = est.f_hat if est is not None else (0.0, 0.0, 0.0, 0.0)
        rotor = list(est.rotor_omega_sq_offset[:n]) if est is not None else [0.0] * n
        iso = est.isolation.rotor if est is not None and est.isolation is not None else 0
        sup = self.core.supervisor
        caps = self.adapter.capabilities if self.adapter is not None else MONITOR_CAPABILITIES
        self.link.send(mavftc.MAVLink_ftc_status_message(
            self.link.t_boot_ms & UINT32_MASK, self._severity, int(sup.strategy), self._severity_channel,
            iso, int(sup.phase), int(est.any_detected) if est is not None else 0, caps, list(f),
            residual_norm(est) if est is not None else 0.0, n, rotor + [0.0] * (FTC_STATUS_ROTORS - n),
        ))

    def _trace_row(self, s: Sample, est: Estimate, norm: float) -> tuple[Any, ...]:
        """One trace row; ``norm`` is ``residual_norm(est)``."""
        sup = self.core.supervisor
        return (s.t_boot_ms, s.t_boot_ms / MS_PER_S, *est.residuals, norm, int(est.any_detected),
                *est.f_hat, *est.rotor_omega_sq_offset, *est.effectiveness,
                est.isolation.rotor if est.isolation is not None else 0,
                SEVERITY_NAMES[self._severity], sup.strategy.name, sup.phase.name)


def residual_norm(est: Estimate) -> float:
    """Largest residual relative to its threshold: ≥ 1 means some channel is over its threshold."""
    acc = 0.0
    for r, th in zip(est.residuals, est.thresholds, strict=True):
        if th > 0.0:
            x = abs(r) / th
            if x > acc:  # max(acc, x) without the call (per sample); keeps acc on ties and NaN alike
                acc = x
    return acc
