"""The adapter seam: how a supervisor action is said in MAVLink for one autopilot.

Owns: the :class:`Adapter` protocol (capabilities, translating actions to MAVLink), the MAVLink
command protocol (:class:`CommandChannel`: COMMAND_LONG, retry until COMMAND_ACK with an
incremented ``confirmation``, give up and report after N tries) and the small message builders
the adapters share. Must not touch: sockets, clocks or pymavlink's connection layer. Time comes
in as ``now_s`` (the link's clock) and messages go out through a ``send`` callable, so this is
testable without a network and the same code serves the SITL, ArduPilot and PX4 adapters.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

from companion.mavlink.dialect import mavftc
from companion.samples import AckResult, CommandAck

#: time_boot_ms is uint32 on the wire (wraps after 49.7 days)
UINT32_MASK = 0xFFFFFFFF

#: Sends one message (a pymavlink message object of the mavftc dialect); returns False when
#: nothing was sent (replay, dry run, no autopilot yet).
SendFn = Callable[[Any], bool]


class CommandOutcome(enum.Enum):
    """How a command ended, as reported in the events."""

    ACCEPTED = "ACCEPTED"
    IN_PROGRESS = "IN_PROGRESS"
    TEMPORARILY_REJECTED = "TEMPORARILY_REJECTED"
    DENIED = "DENIED"
    UNSUPPORTED = "UNSUPPORTED"
    FAILED = "FAILED"
    NO_ACK = "NO_ACK"  # gave up after the last retry
    NOT_SENT = "NOT_SENT"  # dry run / replay / link lost


_RESULT_NAMES = {
    mavftc.MAV_RESULT_ACCEPTED: CommandOutcome.ACCEPTED,
    mavftc.MAV_RESULT_TEMPORARILY_REJECTED: CommandOutcome.TEMPORARILY_REJECTED,
    mavftc.MAV_RESULT_DENIED: CommandOutcome.DENIED,
    mavftc.MAV_RESULT_UNSUPPORTED: CommandOutcome.UNSUPPORTED,
    mavftc.MAV_RESULT_FAILED: CommandOutcome.FAILED,
    mavftc.MAV_RESULT_IN_PROGRESS: CommandOutcome.IN_PROGRESS,
}


def ack_result(outcome: CommandOutcome, assume_accepted: bool = False) -> AckResult:
    """The supervisor's view of a command's final outcome.

    NO_ACK is a timeout; every refusal is REJECTED; NOT_SENT (dry run, replay, monitor-only)
    counts as ACCEPTED only when the caller asks for it, so the log shows what would follow.
    """
    if outcome is CommandOutcome.ACCEPTED:
        return AckResult.ACCEPTED
    if outcome is CommandOutcome.NO_ACK:
        return AckResult.TIMEOUT
    if outcome is CommandOutcome.NOT_SENT and assume_accepted:
        return AckResult.ACCEPTED
    return AckResult.REJECTED


def command_name(command_id: int) -> str:
    """``MAV_CMD_NAV_LAND`` for 21, falling back to the number for unknown ids."""
    entry = mavftc.enums["MAV_CMD"].get(command_id)
    return entry.name if entry is not None else f"MAV_CMD_{command_id}"


@dataclass(frozen=True)
class CommandEvent:
    """Something the command protocol did, for the events file: ``kind`` is command or ack."""

    kind: str  # "command" (sent, with attempt number) or "ack" (final result)
    name: str
    command_id: int
    params: tuple[float, ...]
    attempt: int
    result: CommandOutcome | None = None


@dataclass
class _Pending:
    command_id: int
    params: tuple[float, float, float, float, float, float, float]
    target_system: int
    target_component: int
    attempt: int = 0  # == the confirmation field of the last COMMAND_LONG sent
    next_send_s: float = 0.0
    on_done: Callable[[CommandOutcome], None] | None = None
    in_progress_since_s: float | None = None  # when service() first saw its IN_PROGRESS ack


@dataclass(frozen=True)
class CommandConfig:
    retry_interval_s: float = 0.5
    max_attempts: int = 5  # first send + 4 retries; then NO_ACK
    #: An autopilot that answered IN_PROGRESS and then goes quiet must not hold the command id
    #: (and everything queued behind it) forever: after this long it ends as NO_ACK.
    in_progress_timeout_s: float = 30.0


def _chain(
    first: Callable[[CommandOutcome], None] | None, second: Callable[[CommandOutcome], None]
) -> Callable[[CommandOutcome], None]:
    if first is None:
        return second

    def both(outcome: CommandOutcome) -> None:
        first(outcome)
        second(outcome)

    return both


class CommandChannel:
    """The MAVLink command protocol for COMMAND_LONG, one command in flight per command id.

    A command is resent every ``retry_interval_s`` with ``confirmation`` incremented (0 on the
    first send) until a COMMAND_ACK for its id arrives; after ``max_attempts`` sends without an
    ACK it ends as :attr:`CommandOutcome.NO_ACK`. IN_PROGRESS acks stop the retries but keep the
    command open until a final result (the protocol says so). A COMMAND_ACK names only the
    command id, so two commands with one id must not be in flight together: a second one waits
    in a queue for the first to finish (e.g. SET_MESSAGE_INTERVAL for three streams), and a
    submit identical to one in flight or queued is not sent again: its ``on_done`` is chained
    to that one's, so a re-issued action still hears the outcome.
    """

    def __init__(self, send: SendFn, config: CommandConfig | None = None) -> None:
        self._send = send
        self.config = config or CommandConfig()
        self._pending: dict[int, _Pending] = {}
        self._queued: dict[int, list[_Pending]] = {}
        self._in_progress: set[int] = set()
        self._events: list[CommandEvent] = []
        self.sent_count = 0
        self.gave_up_count = 0

    def submit(
        self,
        command_id: int,
        params: Sequence[float],
        target_system: int,
        target_component: int,
        now_s: float,
        on_done: Callable[[CommandOutcome], None] | None = None,
    ) -> None:
        p = tuple(float(v) for v in params) + (0.0,) * (7 - len(params))
        if len(p) != 7:
            raise ValueError(f"COMMAND_LONG takes 7 params, got {len(params)}")
        new = _Pending(command_id, (p[0], p[1], p[2], p[3], p[4], p[5], p[6]), target_system,
                       target_component, attempt=0, next_send_s=now_s, on_done=on_done)
        current = self._pending.get(command_id)
        if current is not None:
            queue = self._queued.setdefault(command_id, [])
            same = next((q for q in (current, *queue) if q.params == new.params), None)
            if same is None:
                queue.append(new)
            elif on_done is not None:
                same.on_done = _chain(same.on_done, on_done)
            return
        self._pending[command_id] = new
        self.service(now_s)

    def in_flight(self, command_id: int | None = None) -> bool:
        if command_id is None:
            return bool(self._pending)
        return command_id in self._pending

    def next_due_s(self) -> float:
        """When :meth:`service` next has something to do: a send, a retry or a time-out
        (``math.inf`` with nothing in flight)."""
        due = math.inf
        for cid, p in self._pending.items():
            at = (p.in_progress_since_s + self.config.in_progress_timeout_s
                  if cid in self._in_progress and p.in_progress_since_s is not None else p.next_send_s)
            due = min(due, at)
        return due

    def service(self, now_s: float) -> None:
        """Send what is due and give up on what has used all its attempts."""
        if not self._pending:
            return  # the common case, once per poll
        for cid in list(self._pending):
            p = self._pending[cid]
            if cid in self._in_progress:
                if p.in_progress_since_s is None:
                    p.in_progress_since_s = now_s
                elif now_s - p.in_progress_since_s >= self.config.in_progress_timeout_s:
                    self._finish(cid, CommandOutcome.NO_ACK)
                    self.gave_up_count += 1
                continue
            if now_s < p.next_send_s:
                continue
            if p.attempt >= self.config.max_attempts:
                self._finish(cid, CommandOutcome.NO_ACK)
                self.gave_up_count += 1
                continue
            msg = mavftc.MAVLink_command_long_message(
                p.target_system, p.target_component, cid, p.attempt, *p.params
            )
            sent = self._send(msg)
            if not sent:
                self._events.append(CommandEvent("command", command_name(cid), cid, p.params, p.attempt))
                self._finish(cid, CommandOutcome.NOT_SENT)
                continue
            self.sent_count += 1
            self._events.append(CommandEvent("command", command_name(cid), cid, p.params, p.attempt))
            p.attempt += 1
            p.next_send_s = now_s + self.config.retry_interval_s

    def on_ack(self, command_id: int, result: int) -> bool:
        """Feed a COMMAND_ACK; True if it answered a command of ours."""
        if command_id not in self._pending:
            return False
        outcome = _RESULT_NAMES.get(result, CommandOutcome.FAILED)
        if outcome is CommandOutcome.IN_PROGRESS:
            self._in_progress.add(command_id)
            return True
        self._finish(command_id, outcome)
        return True

    def cancel_all(self) -> None:
        """Forget everything in flight (the link was lost: answers would be to stale commands)."""
        self._queued.clear()
        for cid in list(self._pending):
            self._finish(cid, CommandOutcome.NOT_SENT)

    def pop_events(self) -> list[CommandEvent]:
        ev, self._events = self._events, []
        return ev

    def _finish(self, command_id: int, outcome: CommandOutcome) -> None:
        p = self._pending.pop(command_id)
        self._in_progress.discard(command_id)
        self._events.append(CommandEvent("ack", command_name(command_id), command_id, p.params,
                                         p.attempt, outcome))
        queue = self._queued.get(command_id)
        if queue:
            nxt = queue.pop(0)
            nxt.next_send_s = -float("inf")  # due at the next service()
            self._pending[command_id] = nxt
        if p.on_done is not None:
            p.on_done(outcome)


@dataclass(frozen=True)
class AutopilotIdentity:
    """Who the link found by HEARTBEAT: what an adapter is chosen by."""

    system_id: int
    component_id: int
    autopilot: int  # MAV_AUTOPILOT
    vehicle_type: int  # MAV_TYPE


@dataclass
class AdapterStatus:
    """What the adapter last did, for FTC_STATUS and the events."""

    strategy: int = mavftc.MAVFTC_STRATEGY_NONE
    parking_phase: int = mavftc.MAVFTC_PARKING_NONE
    notes: list[str] = field(default_factory=list)


class Adapter(Protocol):
    """How actions are said to one kind of autopilot.

    ``capabilities`` is a MAVFTC_CAPABILITY bitmask of what this autopilot really accepts:
    an adapter never claims what it cannot do (the supervisor and FTC_STATUS rely on it).
    ``apply`` turns one supervisor action into MAVLink (through the command channel or the
    send function); ``stream`` is called once per telemetry sample so that compensation is
    refreshed at the telemetry rate; ``pop_acks`` hands back each command's final outcome
    (matched by the supervisor's command id) for the supervisor.
    """

    name: str
    capabilities: int
    status: AdapterStatus

    def apply(self, action: Any, t_boot_ms: int, now_s: float) -> None: ...

    def stream(self, t_boot_ms: int, now_s: float) -> None: ...

    def pop_acks(self) -> list[CommandAck]: ...

    def on_link_lost(self) -> None: ...


def array_length(msg_cls: Any, field_name: str) -> int:
    """The length of an array field of a dialect message class (e.g. how many rotors fit)."""
    return int(msg_cls.array_lengths[msg_cls.ordered_fieldnames.index(field_name)])


def capability_names(bits: int) -> list[str]:
    """Names of the MAVFTC_CAPABILITY bits set in ``bits`` (for start-up messages)."""
    out = []
    for value, entry in sorted(mavftc.enums["MAVFTC_CAPABILITY"].items()):
        if value and value & bits and value != mavftc.MAVFTC_CAPABILITY_ENUM_END:
            out.append(entry.name.removeprefix("MAVFTC_CAPABILITY_"))
    return out


class AckQueue:
    """The command outcomes an adapter owes the supervisor: ``_acks`` filled, :meth:`pop_acks` drained."""

    _acks: list[CommandAck]
    _assume_accepted: bool
    status: AdapterStatus

    def pop_acks(self) -> list[CommandAck]:
        acks, self._acks = self._acks, []
        return acks

    def _report(self, action_id: int, result: CommandOutcome) -> None:
        """Queue a command's final outcome for the supervisor (a CommandChannel ``on_done``)."""
        if result is CommandOutcome.NOT_SENT and not self._assume_accepted:
            return  # cancelled by a link loss: the supervisor's own ack timeout re-issues it
        if result is not CommandOutcome.ACCEPTED and result is not CommandOutcome.NOT_SENT:
            if self.status.parking_phase != mavftc.MAVFTC_PARKING_NONE:
                self.status.parking_phase = mavftc.MAVFTC_PARKING_FAILED
        self._acks.append(CommandAck(action_id, ack_result(result, self._assume_accepted)))


#: A command refusal that makes an adapter try its next alternative (BRAKE → LOITER, ...).
REFUSED = (CommandOutcome.DENIED, CommandOutcome.UNSUPPORTED, CommandOutcome.FAILED,
           CommandOutcome.TEMPORARILY_REJECTED)


class CommandingAdapter(AckQueue):
    """An adapter that says actions as COMMAND_LONGs with fallbacks: :meth:`_try` (one place for
    "send the first alternative, on a refusal the next, report the last outcome")."""

    autopilot: AutopilotIdentity
    _commands: CommandChannel

    def _send(self, command_id: int, params: tuple[float, ...], now_s: float, on_done: Any) -> None:
        self._commands.submit(command_id, params, self.autopilot.system_id, self.autopilot.component_id,
                              now_s, on_done=on_done)

    def _try(self, alternatives: Sequence[tuple[int, tuple[float, ...]]], now_s: float, action_id: int,
             done_phase: int | None = None) -> None:
        """Send the first alternative; on a refusal the next one; report the last outcome
        (and, if it was accepted, set ``done_phase`` as the parking phase)."""
        first, rest = alternatives[0], alternatives[1:]

        def done(result: CommandOutcome) -> None:
            if result in REFUSED and rest:
                self._try(rest, now_s, action_id, done_phase)
                return
            if done_phase is not None and result is CommandOutcome.ACCEPTED:
                self.status.parking_phase = done_phase
            self._report(action_id, result)

        self._send(first[0], first[1], now_s, done)
