"""The plugin of the project's own SITL autopilot (``python -m sitl serve``).

Owns: how the SITL is recognised (its AUTOPILOT_VERSION signature,
:mod:`companion.mavlink.identity`: its HEARTBEAT says MAV_AUTOPILOT_GENERIC, as any autopilot
without an id of its own does) and how the supervisor's actions are said to it. Must not touch:
sockets, clocks, decisions, or the ``sitl`` package (the companion never imports it; this plugin
only speaks the MAVLink the SITL documents). The link applies nothing to its outputs: the SITL
reports ground contact as it happens and never stops a motor's output behind the allocation.

- Compensate (AFTA, and through parking) → FTC_COMPENSATION with offsets and per-rotor
  effectiveness, streamed at the telemetry rate (one per sample): a lost message is replaced
  within one period, and the SITL's hold-last-value never runs on an old estimate for long.
- SetStrategy → the ``strategy`` field of that stream (PFTC: the SITL's passive FTC controller,
  zero offsets). FTC_COMPENSATION has no acknowledgement, so a strategy change is reported
  accepted once sent; a stream strategy back to NONE is sent once (it clears the SITL's
  compensation) and then the stream stops.
- Hold → MAV_CMD_DO_SET_STANDARD_MODE(POSITION_HOLD); if refused (denied, unsupported, failed or
  temporarily rejected: ``CommandingAdapter._try``, shared with ArduPilot/PX4), MAV_CMD_NAV_LOITER_UNLIM.
- Land → MAV_CMD_NAV_LAND (the SITL lands at its LAND_SPEED, 0.5 m/s by default).
- Disarm → MAV_CMD_COMPONENT_ARM_DISARM(0).
- RotorLossLand → MAV_CMD_ROTOR_LOSS_LAND (MAV_CMD_USER_1: param1 the lost rotor, param2 the
  descent speed; docs/sitl_mavlink.md): the SITL's ROTOR_LOSS mode lands on the other rotors and
  turns the motors off at touchdown; a refusal falls back to parking (the supervisor's).
Each command's final outcome (after the MAVLink retries of :class:`CommandChannel`) is
reported back as a :class:`~companion.samples.CommandAck` with the supervisor's command id.

What the SITL holds when the adapter starts (:class:`CompensationStateWait`): a companion
restarted in flight finds the SITL still flying the dead one's compensation. So on a live link
the adapter asks for FTC_COMPENSATION_STATE (MAV_CMD_REQUEST_MESSAGE) as soon as it is made and
holds every decision (``holds_decisions``: the app freezes the observers, the classifier and
the supervisor; nothing but the request is sent) until a valid state from the autopilot arrives
(the app takes a compensation in force over from it) or :data:`STATE_WAIT_MS` of the autopilot's
clock pass, or the request is refused; then it decides as a fresh companion and says so in a
note. A dry run or a replay asks nothing and holds nothing.
"""

from __future__ import annotations

import math
from typing import Any

from companion.adapters.base import (
    REFUSED,
    UINT32_MASK,
    Adapter,
    AdapterStatus,
    AutopilotIdentity,
    CommandChannel,
    CommandingAdapter,
    CommandOutcome,
    SendFn,
    array_length,
)
from companion.adapters.plugin import AutopilotPlugin
from companion.mavlink.dialect import mavftc
from companion.mavlink.identity import is_project_sitl
from companion.samples import CommandAck
from companion.supervisor import Compensate, Disarm, Hold, Land, RotorLossLand, SetStrategy, Strategy

CAPABILITIES = (
    mavftc.MAVFTC_CAPABILITY_DETECTION
    | mavftc.MAVFTC_CAPABILITY_ESTIMATION
    | mavftc.MAVFTC_CAPABILITY_ISOLATION
    | mavftc.MAVFTC_CAPABILITY_PFTC
    | mavftc.MAVFTC_CAPABILITY_COMPENSATION
    | mavftc.MAVFTC_CAPABILITY_PARKING
    | mavftc.MAVFTC_CAPABILITY_ROTOR_LOSS_LANDING
)
#: The SITL's rotor-loss landing command (its documented use of the first user command)
MAV_CMD_ROTOR_LOSS_LAND = mavftc.MAV_CMD_USER_1

#: FTC_COMPENSATION.rotor_effectiveness holds this many rotors
_MAX_ROTORS = array_length(mavftc.MAVLink_ftc_compensation_message, "rotor_effectiveness")
_PHASE_FOR = {Hold: mavftc.MAVFTC_PARKING_HOLD, Land: mavftc.MAVFTC_PARKING_LAND,
              Disarm: mavftc.MAVFTC_PARKING_DISARM}
#: How long decisions wait for the answer to the FTC_COMPENSATION_STATE request [ms of the
#: autopilot's clock]: the SITL answers at its next frame, and it also sends the state every
#: second (docs/sitl_mavlink.md), so a lost request or answer is made good by the periodic one
#: within this; a fault the SITL does not yet compensate waits at most this long.
STATE_WAIT_MS = 1500
_STRATEGIES = frozenset(int(s) for s in Strategy)


def compensation_state_valid(msg: Any, n_rotors: int) -> bool:
    """FTC_COMPENSATION_STATE's rules (docs/companion.md, input rules): a known strategy, finite
    offsets, each of the first ``rotor_count`` effectiveness values in (0, 1] (``rotor_count`` 0:
    no effectiveness in force, every rotor healthy, as the SITL reports a NONE or offsets-only one)."""
    n = min(int(msg.rotor_count), n_rotors)
    return (int(msg.strategy) in _STRATEGIES and all(math.isfinite(v) for v in msg.u_offset)
            and all(math.isfinite(e) and 0.0 < e <= 1.0 for e in msg.rotor_effectiveness[:n]))


class CompensationStateWait:
    """The wait for FTC_COMPENSATION_STATE after start: asked once, answered, refused or timed out.

    ``holding`` is True from the request until the first of: a valid FTC_COMPENSATION_STATE of
    the autopilot (an answer or the periodic one), a refusal of the request (an autopilot that
    cannot send it), or :data:`STATE_WAIT_MS` of the autopilot's clock from the first sample
    after the request. Each end is said once in ``notes``.
    """

    def __init__(self, autopilot: AutopilotIdentity, commands: CommandChannel, n_rotors: int,
                 now_s: float, notes: list[str], wait_ms: int = STATE_WAIT_MS) -> None:
        self._autopilot = autopilot
        self._n_rotors = n_rotors
        self._notes = notes
        self.wait_ms = wait_ms
        self.holding = True
        self._from_ms: int | None = None
        commands.submit(mavftc.MAV_CMD_REQUEST_MESSAGE, (mavftc.MAVLINK_MSG_ID_FTC_COMPENSATION_STATE,),
                        autopilot.system_id, autopilot.component_id, now_s, on_done=self._answered)

    def on_message(self, msg: Any) -> None:
        if not self.holding or msg.get_type() != "FTC_COMPENSATION_STATE":
            return
        if (msg.get_srcSystem(), msg.get_srcComponent()) != (self._autopilot.system_id,
                                                             self._autopilot.component_id):
            return
        if not compensation_state_valid(msg, self._n_rotors):
            return  # counted by the app; a valid one (the periodic state) may still come in time
        self._release(f"FTC_COMPENSATION_STATE: {Strategy(int(msg.strategy)).name} in force; deciding")

    def tick(self, t_boot_ms: int) -> None:
        """Once per sample, on the autopilot's clock (a reboot's clock restarts the wait)."""
        if not self.holding:
            return
        if self._from_ms is None or t_boot_ms < self._from_ms:
            self._from_ms = t_boot_ms
        elif t_boot_ms - self._from_ms >= self.wait_ms:
            self._release(f"no FTC_COMPENSATION_STATE within {self.wait_ms} ms: deciding afresh")

    def _answered(self, outcome: CommandOutcome) -> None:
        if self.holding and outcome in REFUSED:
            self._release(f"FTC_COMPENSATION_STATE request {outcome.value}: deciding afresh")

    def _release(self, note: str) -> None:
        self.holding = False
        self._notes.append(f"sitl adapter: {note}")


class SitlAdapter(CommandingAdapter):
    """Says actions to the project's SITL; see the module docstring for the mapping."""

    name = "sitl"
    capabilities = CAPABILITIES

    def __init__(self, autopilot: AutopilotIdentity, send: SendFn, commands: CommandChannel,
                 n_rotors: int, *, assume_accepted: bool = False,
                 ask_state_at_s: float | None = None) -> None:
        self.autopilot = autopilot
        self._send_msg = send
        self._commands = commands
        self._n_rotors = n_rotors
        #: Dry run / replay: nothing is sent, and the supervisor is told commands were accepted
        #: so that the log shows the whole decision sequence it would have run.
        self._assume_accepted = assume_accepted
        self.status = AdapterStatus()
        self._strategy = mavftc.MAVFTC_STRATEGY_NONE
        self._u_offset: list[float] = [0.0, 0.0, 0.0, 0.0]
        self._effectiveness: list[float] = [1.0] * n_rotors
        self._send_clear = False
        self._acks: list[CommandAck] = []
        self.compensation_sent = 0
        #: ``ask_state_at_s`` (the link's clock): ask the SITL what it holds, decide nothing before
        self._state_wait = None if ask_state_at_s is None else CompensationStateWait(
            autopilot, commands, n_rotors, ask_state_at_s, self.status.notes)

    @property
    def holds_decisions(self) -> bool:
        """True while the SITL's FTC_COMPENSATION_STATE is awaited (the module docstring)."""
        wait = self._state_wait
        return wait is not None and wait.holding

    def on_message(self, msg: Any) -> None:
        """A message from the link (the app forwards each one): the awaited state."""
        if self._state_wait is not None:
            self._state_wait.on_message(msg)

    # -- actions ---------------------------------------------------------------------
    def apply(self, action: Any, t_boot_ms: int, now_s: float) -> None:
        if isinstance(action, Compensate):
            self._u_offset = [float(v) for v in action.u_offset]
            self._effectiveness = [float(v) for v in action.effectiveness]
        elif isinstance(action, SetStrategy):
            self._strategy = int(action.strategy)
            self.status.strategy = self._strategy
            if action.strategy is Strategy.NONE:
                self._u_offset = [0.0, 0.0, 0.0, 0.0]
                self._effectiveness = [1.0] * self._n_rotors
                self._send_clear = True
            sent = self._stream_now(t_boot_ms)
            self._report(action.command_id, CommandOutcome.ACCEPTED if sent else CommandOutcome.NOT_SENT)
        elif isinstance(action, Hold):
            self.status.parking_phase = _PHASE_FOR[Hold]
            self._try([(mavftc.MAV_CMD_DO_SET_STANDARD_MODE, (mavftc.MAV_STANDARD_MODE_POSITION_HOLD,)),
                       (mavftc.MAV_CMD_NAV_LOITER_UNLIM, ())], now_s, action.command_id)
        elif isinstance(action, Land):
            self.status.parking_phase = _PHASE_FOR[Land]
            self._try([(mavftc.MAV_CMD_NAV_LAND, ())], now_s, action.command_id)
        elif isinstance(action, RotorLossLand):
            self._try([(MAV_CMD_ROTOR_LOSS_LAND, (float(action.rotor), float(action.speed_m_s)))],
                      now_s, action.command_id)
        elif isinstance(action, Disarm):
            self.status.parking_phase = _PHASE_FOR[Disarm]
            self._try([(mavftc.MAV_CMD_COMPONENT_ARM_DISARM, (0.0,))], now_s, action.command_id,
                      done_phase=mavftc.MAVFTC_PARKING_DONE)
        else:
            self.status.notes.append(f"sitl adapter: no MAVLink for action {type(action).__name__}")

    def stream(self, t_boot_ms: int, now_s: float) -> None:
        """Once per telemetry sample: refresh the compensation the SITL holds."""
        if self._state_wait is not None:
            self._state_wait.tick(t_boot_ms)
        if self._strategy != mavftc.MAVFTC_STRATEGY_NONE or self._send_clear:
            self._stream_now(t_boot_ms)

    def on_link_lost(self) -> None:
        # Nothing to withdraw: the SITL keeps the last compensation (the safest thing to keep
        # while blind; its own companion-loss failsafe lands if our heartbeat stops too).
        pass

    # -- helpers ---------------------------------------------------------------------
    def _stream_now(self, t_boot_ms: int) -> bool:
        self._send_clear = False
        n = min(self._n_rotors, _MAX_ROTORS)
        eff = self._effectiveness[:n] + [0.0] * (_MAX_ROTORS - n)
        msg = mavftc.MAVLink_ftc_compensation_message(
            int(t_boot_ms) & UINT32_MASK, self.autopilot.system_id, self.autopilot.component_id,
            self._strategy, self._u_offset, n, eff,
        )
        sent = self._send_msg(msg)
        if sent:
            self.compensation_sent += 1
        return sent


def _make_adapter(autopilot: AutopilotIdentity, link: Any, assume_accepted: bool) -> Adapter:
    # Asked only where it can be answered: a dry run or a replay sends nothing, so holds nothing.
    return SitlAdapter(autopilot, link.send, link.commands, link.profile.n_rotors,
                       assume_accepted=assume_accepted,
                       ask_state_at_s=None if assume_accepted else link.now_s)


def _is_project_sitl(version: Any) -> bool:
    return is_project_sitl(version.flight_custom_version)


PLUGIN = AutopilotPlugin(name="sitl", by_version=_is_project_sitl, make_adapter=_make_adapter)

__all__ = ["CAPABILITIES", "MAV_CMD_ROTOR_LOSS_LAND", "PLUGIN", "STATE_WAIT_MS", "CompensationStateWait",
           "SitlAdapter", "compensation_state_valid"]
