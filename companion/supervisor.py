"""The FTC supervisor (§4.2): decides *what* to do for a severity level; plus the core pipeline.

Owns: the :class:`Strategy` and :class:`ParkingPhase` enums (values match MAVFTC_STRATEGY /
MAVFTC_PARKING_PHASE), the action dataclasses (Compensate, SetStrategy, Hold, Land, Disarm), the
event dataclasses for the JSONL log, the parking state machine (hold → stable or timeout → land
→ touchdown → disarm, compensation kept on throughout), what to do with a rejected or
timed-out command, and :class:`FtcCore`, which chains observers → classifier → supervisor for
one sample through two small seams (:class:`FaultObserver`, :class:`SeverityRater`; the nulls
``companion.observers.NoFaultObserver`` and ``companion.severity.FixedSeverity`` fit them).
Must not touch: the bounds files (the caller loads the settings), MAVLink, sockets, clocks (time
is the sample's), the command retry protocol (the adapter retries until COMMAND_ACK and reports
the outcome as a :class:`~companion.samples.CommandAck`), how an action is said to a given
autopilot.

Sign convention: the autopilot *adds* ``u_offset`` to its U command. The observers estimate the
fault f as "what acts on the body minus what healthy rotors would give", so the offset that
cancels it is ``-f̂``. When a rotor is isolated and its effectiveness is sent too, the part of
f̂ that the effectiveness already explains is taken out of the offset, so the fault is not
compensated twice.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import IntEnum
from typing import TYPE_CHECKING, NamedTuple, Protocol

from companion.contact import ContactConfig, GroundContactRule
from companion.model.config import require
from companion.model.mixer import Mixer
from companion.observers import (
    CHANNELS,
    DetectionConfig,
    Estimate,
    IsolationConfig,
    ObserverBank,
    ObserverConfig,
)
from companion.rotor_lost import RotorLostBounds, RotorLostRater
from companion.samples import AckResult, CommandAck, Sample, Vec3, Vec4
from companion.severity import Channel, Severity, SeverityClassifier, SeverityConfig, SeverityState

if TYPE_CHECKING:
    from companion.model.vehicle import VehicleProfile


class Strategy(IntEnum):
    NONE = 0
    PFTC = 1
    AFTC = 2
    PARKING = 3
    #: The autopilot's rotor-loss landing (docs/rotor_loss.md): one command, no compensation
    ROTOR_LOSS = 4


class ParkingPhase(IntEnum):
    NONE = 0
    HOLD = 1
    LAND = 2
    DISARM = 3
    DONE = 4
    FAILED = 5


STRATEGY_FOR: dict[Severity, Strategy] = {
    Severity.NA: Strategy.NONE,
    Severity.PFTA: Strategy.PFTC,
    Severity.AFTA: Strategy.AFTC,
    Severity.PARKING: Strategy.PARKING,
    Severity.ROTOR_LOST: Strategy.ROTOR_LOSS,
}
#: The severity each strategy answers (a resumed strategy's starting level)
SEVERITY_FOR: dict[Strategy, Severity] = {v: k for k, v in STRATEGY_FOR.items()}
#: Autopilot time in ms per second
MS_PER_S = 1000.0


@dataclass(frozen=True)
class SupervisorConfig:
    land_speed_m_s: float = 0.5
    stable_speed_m_s: float = 0.3
    stable_rate_rad_s: float = 0.2
    stable_tilt_rad: float = 0.15
    stable_hold_s: float = 1.0
    #: Land anyway if the vehicle has not become stable this long after the hold.
    hold_timeout_s: float = 10.0
    #: Re-issue a rejected / timed-out command this many times before the fallback.
    max_attempts: int = 3
    #: No acknowledgement at all after this long counts as a timeout.
    ack_timeout_s: float = 10.0
    #: After a land or disarm command has failed for good, try again this often.
    failed_retry_interval_s: float = 5.0
    use_rotor_effectiveness: bool = True
    #: The rotor-loss landing's descent speed (MAV_CMD_ROTOR_LOSS_LAND param2)
    rotor_loss_descent_m_s: float = 0.5
    #: Touchdown needs the vehicle within this height above the take-off level (the last height
    #: reported on the ground before the landing, else the local origin where it armed) ...
    touchdown_height_m: float = 1.0
    #: ... moving vertically slower than this ...
    touchdown_speed_m_s: float = 0.3
    #: ... for this long, on the autopilot's clock, with the autopilot itself landing.
    touchdown_dwell_s: float = 0.3

    def __post_init__(self) -> None:
        require(self.land_speed_m_s > 0.0, "supervisor.land_speed_m_s", "must be > 0")
        require(self.rotor_loss_descent_m_s > 0.0, "supervisor.rotor_loss_descent_m_s", "must be > 0")
        require(self.max_attempts >= 1, "supervisor.max_attempts", "must be >= 1")
        require(self.hold_timeout_s > 0.0, "supervisor.hold_timeout_s", "must be > 0")
        require(self.ack_timeout_s > 0.0, "supervisor.ack_timeout_s", "must be > 0")
        require(self.touchdown_height_m > 0.0, "supervisor.touchdown_height_m", "must be > 0")
        require(self.touchdown_speed_m_s > 0.0, "supervisor.touchdown_speed_m_s", "must be > 0")
        require(self.touchdown_dwell_s >= 0.0, "supervisor.touchdown_dwell_s", "must be >= 0")


# ----------------------------------------------------------------------------- actions
@dataclass(frozen=True, slots=True)
class Compensate:
    """Stream: additive U offsets (N, N m; FLU) and per-rotor effectiveness (1 = healthy)."""

    u_offset: Vec4
    effectiveness: tuple[float, ...]
    strategy: Strategy


@dataclass(frozen=True, slots=True)
class SetStrategy:
    """Command: switch the autopilot's controller profile (NONE/AFTC normal, PFTC, PARKING)."""

    command_id: int
    strategy: Strategy


@dataclass(frozen=True, slots=True)
class Hold:
    """Command: hold position (NWU, m) — fault parking's first step."""

    command_id: int
    position_m: Vec3


@dataclass(frozen=True, slots=True)
class Land:
    command_id: int
    speed_m_s: float


@dataclass(frozen=True, slots=True)
class Disarm:
    command_id: int


@dataclass(frozen=True, slots=True)
class RotorLossLand:
    """Command: the autopilot's rotor-loss landing on the other rotors (1-based ``rotor`` lost)."""

    command_id: int
    rotor: int
    speed_m_s: float


Command = SetStrategy | Hold | Land | Disarm | RotorLossLand
Action = Compensate | Command


# ----------------------------------------------------------------------------- events
@dataclass(frozen=True, slots=True)
class DetectionEvent:
    t_boot_ms: int
    channel: str
    type: str = field(default="detection", init=False)


@dataclass(frozen=True, slots=True)
class IsolationEvent:
    t_boot_ms: int
    rotor: int
    magnitude: float
    unit: str = "rad2/s2"
    type: str = field(default="isolation", init=False)


@dataclass(frozen=True, slots=True)
class SeverityEvent:
    t_boot_ms: int
    level: str  # NA / PFTA / AFTA / PARKING
    channel: str  # thrust / roll / pitch / yaw / rotor / none
    rotor: int = 0
    type: str = field(default="severity", init=False)


@dataclass(frozen=True, slots=True)
class StrategyEvent:
    t_boot_ms: int
    strategy: str
    type: str = field(default="strategy", init=False)


@dataclass(frozen=True, slots=True)
class ParkingEvent:
    t_boot_ms: int
    phase: str
    reason: str
    type: str = field(default="parking", init=False)


@dataclass(frozen=True, slots=True)
class CommandFailedEvent:
    t_boot_ms: int
    name: str
    result: str
    attempts: int
    fallback: str
    type: str = field(default="command_failed", init=False)


@dataclass(frozen=True, slots=True)
class RotorLostEvent:
    """A rotor rated lost (severity ROTOR_LOST) and the rule that rated it (companion.rotor_lost)."""

    t_boot_ms: int
    rotor: int
    source: str  # "esc speed" / "effectiveness"
    type: str = field(default="rotor_lost", init=False)


Event = (RotorLostEvent | DetectionEvent | IsolationEvent | SeverityEvent | StrategyEvent | ParkingEvent
         | CommandFailedEvent)


@dataclass(frozen=True, slots=True)
class Decision:
    actions: tuple[Action, ...]
    events: tuple[Event, ...]
    strategy: Strategy
    phase: ParkingPhase


@dataclass(slots=True)
class _Pending:
    action: Command
    attempts: int
    t_sent_s: float


def command_name(a: Command) -> str:
    return type(a).__name__.lower()


# ----------------------------------------------------------------------------- supervisor
class Supervisor:
    """Maps severity to actions; runs fault parking. One instance per vehicle."""

    def __init__(self, cfg: SupervisorConfig, mixer: Mixer, contact: ContactConfig | None = None) -> None:
        self.cfg = cfg
        self.mixer = mixer
        #: Touchdown is the companion's one contact rule (companion.contact), fed from the land
        #: command on; it disarms on the autopilot's own on-ground flag or a settled contact.
        self.contact_cfg = contact or ContactConfig()
        self.n_rotors = mixer.n_rotors
        self._next_id = 1
        self.reset()

    def reset(self) -> None:
        self.strategy = Strategy.NONE
        self.phase = ParkingPhase.NONE
        self._pending: dict[int, _Pending] = {}
        self._stable_since: float | None = None
        self._phase_since = 0.0
        self._hold_resolved = False
        self._contact = GroundContactRule(self.contact_cfg)
        self._failed_cmd: Command | None = None
        self._failed_since = 0.0
        self._compensating = False
        #: The take-off level (height last reported on the ground outside a landing)
        self._ground_z_m = 0.0
        #: The rotor-loss landing was refused for good: parking is the fallback, and stays
        self._rotor_loss_refused = False
        self._position_m: Vec3 = (0.0, 0.0, 0.0)
        self._land_accepted = False  # the autopilot accepted fault parking's LAND
        self._near_since_s: float | None = None
        self._t_s = 0.0
        self._t_ms = 0
        self._quiet = Decision((), (), Strategy.NONE, ParkingPhase.NONE)

    def resume(self, strategy: Strategy) -> None:
        """Take over a strategy the autopilot already applies (a restarted companion): no
        command to switch to it; compensation streamed from the next sample (AFTC, PARKING);
        fault parking resumes at its hold, the hold taken as granted."""
        self.strategy = strategy
        self._compensating = strategy in (Strategy.AFTC, Strategy.PARKING)
        if strategy is Strategy.PARKING:
            self.phase = ParkingPhase.HOLD
            self._phase_since = self._t_s
            self._hold_resolved = True

    # -- inputs -------------------------------------------------------------------------
    def step(self, s: Sample, est: Estimate, sev: SeverityState) -> Decision:
        self._t_s, self._t_ms = s.t_s, s.t_boot_ms
        if s.on_ground and self.phase not in _LANDING_PHASES:
            self._ground_z_m = s.position_m[2]
        if (sev.level is Severity.NA and self.strategy is Strategy.NONE and not self._pending
                and not self._compensating):
            return self._quiet  # nothing to decide: the common sample, without allocations
        actions: list[Action] = []
        events: list[Event] = []
        self._position_m = s.position_m
        target = STRATEGY_FOR[sev.level]
        if self.strategy is Strategy.ROTOR_LOSS:
            target = Strategy.ROTOR_LOSS  # the rotor-loss landing is never left
        elif target is Strategy.ROTOR_LOSS and self._rotor_loss_refused:
            target = Strategy.PARKING
        elif self.strategy is Strategy.PARKING and target is not Strategy.ROTOR_LOSS:
            target = Strategy.PARKING  # parking is never left, but for a rotor lost
        if target is not self.strategy:
            if target is Strategy.ROTOR_LOSS:
                self._start_rotor_loss(sev.rotor, actions, events)
            else:
                self._start_strategy(target, actions, events)
        self._check_ack_timeouts(actions, events)
        if self.strategy in (Strategy.AFTC, Strategy.PARKING) and self.phase is not ParkingPhase.DONE:
            actions.append(self.compensation(est))
            self._compensating = True
        elif self._compensating:
            # Leaving AFTC: clear what the autopilot holds.
            actions.append(Compensate((0.0, 0.0, 0.0, 0.0), (1.0,) * self.n_rotors, self.strategy))
            self._compensating = False
        if self.strategy is Strategy.PARKING:
            self._parking(s, actions, events)
        elif (self.strategy is Strategy.ROTOR_LOSS and self.phase is ParkingPhase.LAND
              and s.armed is False):
            # the autopilot turns the motors off at touchdown itself
            self._enter_phase(ParkingPhase.DONE, "disarmed", events)
        return Decision(tuple(actions), tuple(events), self.strategy, self.phase)

    def _start_strategy(self, target: Strategy, actions: list[Action], events: list[Event]) -> None:
        self.strategy = target
        events.append(StrategyEvent(self._t_ms, target.name))
        actions.append(self._command(SetStrategy(0, target)))
        if target is Strategy.PARKING:
            self._enter_phase(ParkingPhase.HOLD, "severity PARKING", events)
            self._hold_resolved = False
            actions.append(self._command(Hold(0, self._position_m)))

    def _start_rotor_loss(self, rotor: int, actions: list[Action], events: list[Event]) -> None:
        """One command, at once: the autopilot flies the landing (no strategy stream, no
        compensation: its rotor-loss law ignores both)."""
        self.strategy = Strategy.ROTOR_LOSS
        events.append(StrategyEvent(self._t_ms, Strategy.ROTOR_LOSS.name))
        self._pending.clear()  # parking's commands in flight are superseded
        self._failed_cmd = None
        self._enter_phase(ParkingPhase.LAND, f"rotor {rotor} lost", events)
        actions.append(self._command(RotorLossLand(0, rotor, self.cfg.rotor_loss_descent_m_s)))

    def on_ack(self, ack: CommandAck) -> Decision:
        """Feed the adapter's outcome of a command (after its own MAVLink retries)."""
        actions: list[Action] = []
        events: list[Event] = []
        p = self._pending.pop(ack.command_id, None)
        if p is not None:
            if ack.result is AckResult.ACCEPTED:
                self._accepted(p.action, events)
            else:
                self._failed(p, ack.result, actions, events)
        return Decision(tuple(actions), tuple(events), self.strategy, self.phase)

    @property
    def pending_commands(self) -> tuple[Command, ...]:
        return tuple(p.action for p in self._pending.values())

    # -- compensation -------------------------------------------------------------------
    def compensation(self, est: Estimate) -> Compensate:
        f = est.f_hat
        eff = [1.0] * self.n_rotors
        fx = [f[0], f[1], f[2], f[3]]
        iso = est.isolation
        if self.cfg.use_rotor_effectiveness and iso is not None:
            i = iso.rotor - 1
            e = est.effectiveness[i]
            eff[i] = e
            # The effectiveness already accounts for (e - 1)·ω² on that rotor; the offset carries
            # only the rest of f̂ (e.g. what the [0.05, 1] clamp leaves out).
            dw = (e - 1.0) * est.omega_sq_model[i]
            m = self.mixer.matrix
            for k in range(4):
                fx[k] -= m[k][i] * dw
        return Compensate((-fx[0], -fx[1], -fx[2], -fx[3]), tuple(eff), self.strategy)

    # -- parking ------------------------------------------------------------------------
    def _parking(self, s: Sample, actions: list[Action], events: list[Event]) -> None:
        cfg = self.cfg
        t = s.t_s
        ph = self.phase
        if ph is ParkingPhase.HOLD:
            v = math.sqrt(sum(x * x for x in s.velocity_m_s))
            w = max(abs(x) for x in s.rates_rad_s)
            tilt = max(abs(s.euler_rad[0]), abs(s.euler_rad[1]))
            if v < cfg.stable_speed_m_s and w < cfg.stable_rate_rad_s and tilt < cfg.stable_tilt_rad:
                if self._stable_since is None:
                    self._stable_since = t
            else:
                self._stable_since = None
            stable = self._stable_since is not None and t - self._stable_since >= cfg.stable_hold_s
            if self._hold_resolved and stable:
                self._start_land("stable", actions, events)
            elif t - self._phase_since >= cfg.hold_timeout_s:
                self._start_land("hold timeout", actions, events)
        elif ph in (ParkingPhase.LAND, ParkingPhase.FAILED) and self._failed_cmd is None:
            c = self._contact
            c.update(t, s.position_m[2], s.velocity_m_s[2], s.on_ground, True)
            if self._touchdown(s, t, bool(s.on_ground) or c.settled(t)):
                self._enter_phase(ParkingPhase.DISARM, "touchdown", events)
                actions.append(self._command(Disarm(0)))
        elif ph is ParkingPhase.DISARM and s.armed is False:
            self._enter_phase(ParkingPhase.DONE, "disarmed", events)
        if self._failed_cmd is not None and t - self._failed_since >= cfg.failed_retry_interval_s:
            cmd = self._failed_cmd
            self._failed_cmd = None
            actions.append(self._command(cmd))

    def _touchdown(self, s: Sample, t: float, contact: bool) -> bool:
        """Touchdown: the autopilot is landing (it reports LANDING / ON_GROUND, or, when it
        reports no landed state, it accepted the LAND), the vehicle is on the ground by its flag
        or a settled contact (``contact``, the contact rule's), and it has been within
        ``touchdown_height_m`` of the take-off level, vertically slower than
        ``touchdown_speed_m_s``, for ``touchdown_dwell_s``. Never the companion's own LAND
        phase alone, never a stop in the air (a wobble at hold height is not near the ground)."""
        cfg = self.cfg
        reported = s.landing_reported
        autopilot_landing = reported if reported is not None else self._land_accepted
        near = (s.position_m[2] - self._ground_z_m <= cfg.touchdown_height_m
                and abs(s.velocity_m_s[2]) <= cfg.touchdown_speed_m_s)
        if not near:
            self._near_since_s = None
            return False
        if self._near_since_s is None:
            self._near_since_s = t
        return bool(autopilot_landing) and contact and t - self._near_since_s >= cfg.touchdown_dwell_s

    def _start_land(self, reason: str, actions: list[Action], events: list[Event]) -> None:
        self._enter_phase(ParkingPhase.LAND, reason, events)
        self._contact = GroundContactRule(self.contact_cfg)
        actions.append(self._command(Land(0, self.cfg.land_speed_m_s)))

    def _enter_phase(self, phase: ParkingPhase, reason: str, events: list[Event]) -> None:
        self.phase = phase
        self._phase_since = self._t_s
        events.append(ParkingEvent(self._t_ms, phase.name, reason))

    # -- commands and acknowledgements ---------------------------------------------------
    def _command(self, a: Command, attempts: int = 1) -> Command:
        cid = self._next_id
        self._next_id += 1
        a = _with_id(a, cid)
        self._pending[cid] = _Pending(a, attempts, self._t_s)
        return a

    def _check_ack_timeouts(self, actions: list[Action], events: list[Event]) -> None:
        if not self._pending:
            return
        late = [cid for cid, p in self._pending.items() if self._t_s - p.t_sent_s >= self.cfg.ack_timeout_s]
        for cid in late:
            self._failed(self._pending.pop(cid), AckResult.TIMEOUT, actions, events)

    def _accepted(self, a: Command, events: list[Event]) -> None:
        if isinstance(a, Land):
            self._land_accepted = True
        if isinstance(a, Hold):
            self._hold_resolved = True
        elif isinstance(a, Land) and self.phase is ParkingPhase.FAILED:
            self._enter_phase(ParkingPhase.LAND, "land accepted", events)
        elif isinstance(a, Disarm) and self.phase in (ParkingPhase.DISARM, ParkingPhase.FAILED):
            self._enter_phase(ParkingPhase.DONE, "disarm accepted", events)

    def _failed(self, p: _Pending, result: AckResult, actions: list[Action], events: list[Event]) -> None:
        a = p.action
        # A refused rotor-loss landing is not asked again: the refusal (no such mode, no design
        # for this vehicle, not flying) does not change within the tens of milliseconds the
        # vehicle has, and parking is better begun now; an unanswered one is retried.
        retry = not (isinstance(a, RotorLossLand) and result is AckResult.REJECTED)
        if retry and p.attempts < self.cfg.max_attempts:
            actions.append(self._command(a, p.attempts + 1))
            return
        name = command_name(a)
        if isinstance(a, RotorLossLand):
            # Parking cannot fly a lost rotor, but it is what every autopilot has: hold, land.
            events.append(CommandFailedEvent(self._t_ms, name, result.value, p.attempts, "parking"))
            self._rotor_loss_refused = True
            if self.strategy is Strategy.ROTOR_LOSS:
                self.phase = ParkingPhase.NONE
                self._start_strategy(Strategy.PARKING, actions, events)
        elif isinstance(a, Hold):
            # Cannot hold: landing now is still safer than flying on with the fault.
            events.append(CommandFailedEvent(self._t_ms, name, result.value, p.attempts, "land"))
            if self.phase is ParkingPhase.HOLD:
                self._hold_resolved = True
                self._start_land("hold not accepted", actions, events)
        elif isinstance(a, Land | Disarm):
            # Nothing safer to fall back to: report and keep trying at a slower pace.
            events.append(CommandFailedEvent(self._t_ms, name, result.value, p.attempts, "retry later"))
            self._enter_phase(ParkingPhase.FAILED, f"{name} {result.value}", events)
            self._failed_cmd = a
            self._failed_since = self._t_s
        else:
            events.append(CommandFailedEvent(self._t_ms, name, result.value, p.attempts, "none"))


def _with_id(a: Command, cid: int) -> Command:
    if isinstance(a, SetStrategy):
        return SetStrategy(cid, a.strategy)
    if isinstance(a, Hold):
        return Hold(cid, a.position_m)
    if isinstance(a, Land):
        return Land(cid, a.speed_m_s)
    if isinstance(a, RotorLossLand):
        return RotorLossLand(cid, a.rotor, a.speed_m_s)
    return Disarm(cid)


# ----------------------------------------------------------------------------- pipeline
_LANDING_PHASES = frozenset((ParkingPhase.LAND, ParkingPhase.DISARM, ParkingPhase.DONE, ParkingPhase.FAILED))
#: A StepResult built from its fields without its generated ``__new__`` (per sample; the same object)
_new_tuple = tuple.__new__


class StepResult(NamedTuple):
    """What one sample gave; an immutable typed record, one per sample (hence a NamedTuple)."""

    estimate: Estimate
    severity: SeverityState
    decision: Decision

    @property
    def actions(self) -> tuple[Action, ...]:
        return self.decision.actions

    @property
    def events(self) -> tuple[Event, ...]:
        return self.decision.events


class FaultObserver(Protocol):
    """What FtcCore asks of fault detection and estimation, one sample at a time
    (:class:`~companion.observers.ObserverBank`; the null one is
    :class:`~companion.observers.NoFaultObserver`)."""

    mixer: Mixer

    def step(self, s: Sample, freeze: bool = False, landing: bool = False) -> Estimate: ...

    def reset(self) -> None: ...

    def reinitialise(self) -> None: ...


class SeverityRater(Protocol):
    """What FtcCore asks of the severity rating (:class:`~companion.severity.SeverityClassifier`;
    the null one is :class:`~companion.severity.FixedSeverity`)."""

    def update(self, t_s: float, f_hat: tuple[float, ...], rotor_offsets: tuple[float, ...],
               frozen: bool = False) -> SeverityState: ...

    def reset(self) -> None: ...


class CoreSettings(Protocol):
    """The parts of ``companion.bounds.FtcSettings`` the core reads (the bounds loader builds
    them; this module does not import it, since the bounds schema holds a SupervisorConfig)."""

    @property
    def severity(self) -> SeverityConfig: ...

    @property
    def observer(self) -> ObserverConfig: ...

    @property
    def detection(self) -> DetectionConfig: ...

    @property
    def isolation(self) -> IsolationConfig: ...

    @property
    def supervisor(self) -> SupervisorConfig: ...


class FtcCore:
    """observers → severity → supervisor for one vehicle, one sample at a time.

    The link calls ``step(sample)`` per sample (``freeze=True`` while it has no fresh data),
    ``on_ack(ack)`` per command outcome, ``link_lost()`` / ``link_restored()`` on heartbeat
    loss; an adapter turns the returned actions into MAVLink. ``observer`` and ``classifier``
    replace the parts built from ``settings`` (an ObserverBank, a SeverityClassifier): a new
    estimator, or a null one for a monitor-only run, plugs in here.
    """

    def __init__(self, profile: VehicleProfile, settings: CoreSettings, *,
                 observer: FaultObserver | None = None, classifier: SeverityRater | None = None) -> None:
        self.settings = settings
        self.observers: FaultObserver = observer if observer is not None else ObserverBank(
            profile, settings.observer, settings.detection, settings.isolation)
        self.classifier: SeverityRater = classifier if classifier is not None else SeverityClassifier(
            settings.severity, profile.n_rotors)
        self.supervisor = Supervisor(settings.supervisor, self.observers.mixer, settings.observer.contact)
        #: The severity beyond PARKING (companion.rotor_lost); its bounds are the settings' own
        #: ``rotor_loss`` where they carry one
        rl_cfg = getattr(settings, "rotor_loss", None)
        self.rotor_loss = RotorLostRater(rl_cfg if isinstance(rl_cfg, RotorLostBounds) else RotorLostBounds(),
                                         profile.n_rotors, profile.hover_omega_sq_rad2_s2)
        self._link_up = True
        self._zeros = (0.0,) * profile.n_rotors
        #: Channels of a resumed compensation whose first detection is not a new fault
        self._known: frozenset[str] = frozenset()

    def step(self, s: Sample, freeze: bool = False) -> StepResult:
        freeze = freeze or not self._link_up
        # While fault parking lands the vehicle the observers watch for the touchdown themselves
        # (the landed flag lags it, and the ground's reaction must not become f̂ / compensation).
        est = self.observers.step(s, freeze, self.supervisor.phase in _LANDING_PHASES)
        # Rotor bounds rate an isolated rotor only: a collective thrust fault also maps to equal
        # ω² offsets on every rotor, and that is a thrust fault, rated by the thrust bounds.
        iso = est.isolation
        if iso is None:
            rotor_off = self._zeros
        else:
            k = iso.rotor - 1
            rotor_off = tuple(v if i == k else 0.0 for i, v in enumerate(est.rotor_omega_sq_offset))
        sev = self.classifier.update(s.t_s, est.f_hat, rotor_off, est.frozen)
        rl = self.rotor_loss
        newly_lost = rl.update(s, est, freeze or est.frozen)
        if rl.lost_rotor:
            sev = SeverityState(Severity.ROTOR_LOST, Channel.ROTOR, rl.lost_rotor, newly_lost, sev.levels)
        new = est.new_detections
        if new and self._known:
            # a resumed compensation's own channels: the detector finding the fault in force
            # again is no new fault (each is passed over once)
            known = self._known
            self._known = known - set(new)
            new = tuple(ch for ch in new if ch not in known)
        changed_iso = est.isolation_changed and iso is not None
        if freeze:
            # No commands on stale data: the supervisor waits for the link.
            d = Decision((), (), self.supervisor.strategy, self.supervisor.phase)
        else:
            d = self.supervisor.step(s, est, sev)
        if new or changed_iso or newly_lost or sev.changed:  # (most samples have none: no list)
            events: list[Event] = [DetectionEvent(s.t_boot_ms, ch) for ch in new]
            if changed_iso:
                assert iso is not None
                events.append(IsolationEvent(s.t_boot_ms, iso.rotor, iso.magnitude, iso.unit))
            if newly_lost:
                events.append(RotorLostEvent(s.t_boot_ms, rl.lost_rotor, rl.source))
            if sev.changed:
                ch = "none" if sev.channel is Channel.NONE else (
                    "rotor" if sev.channel is Channel.ROTOR else CHANNELS[sev.channel - 1])
                events.append(SeverityEvent(s.t_boot_ms, sev.level.name, ch, sev.rotor))
            d = Decision(d.actions, tuple(events) + d.events, d.strategy, d.phase)
        return _new_tuple(StepResult, (est, sev, d))

    def on_ack(self, ack: CommandAck) -> Decision:
        return self.supervisor.on_ack(ack)

    def resume(self, t_ms: int, strategy: Strategy, u_offset: Vec4, effectiveness: Sequence[float],
               omega_sq_rad2_s2: float) -> Vec4:
        """Start from a compensation the autopilot already applies (FTC_COMPENSATION_STATE):
        f̂ is what that compensation says (u_offset = -(f̂ - the effectiveness' share at
        ``omega_sq_rad2_s2`` per rotor), the inverse of :meth:`Supervisor.compensation`), the
        observers and the classifier are seeded with it, the supervisor takes the strategy
        over. Returns the seeded f̂."""
        m = self.supervisor.mixer.matrix
        f = [-u_offset[k] for k in range(4)]
        for i, e in enumerate(effectiveness[:self.supervisor.n_rotors]):
            dw = (e - 1.0) * omega_sq_rad2_s2
            for k in range(4):
                f[k] += m[k][i] * dw
        f_hat = (f[0], f[1], f[2], f[3])
        seed = getattr(self.observers, "seed", None)
        if seed is not None:
            seed(f_hat)
        seed_sev = getattr(self.classifier, "seed", None)
        if seed_sev is not None:
            levels = seed_sev(t_ms / MS_PER_S, f_hat, SEVERITY_FOR[strategy])
            self._known = frozenset(CHANNELS[i] for i in range(4) if levels[i] is not Severity.NA)
        self.supervisor.resume(strategy)
        return f_hat

    def link_lost(self) -> None:
        self._link_up = False

    def link_restored(self) -> None:
        self._link_up = True
        self.observers.reinitialise()
