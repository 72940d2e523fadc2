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
Each command's final outcome (after the MAVLink retries of :class:`CommandChannel`) is
reported back as a :class:`~companion.samples.CommandAck` with the supervisor's command id.
"""

from __future__ import annotations

from typing import Any

from companion.adapters.base import (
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
from companion.supervisor import Compensate, Disarm, Hold, Land, SetStrategy, Strategy

CAPABILITIES = (
    mavftc.MAVFTC_CAPABILITY_DETECTION
    | mavftc.MAVFTC_CAPABILITY_ESTIMATION
    | mavftc.MAVFTC_CAPABILITY_ISOLATION
    | mavftc.MAVFTC_CAPABILITY_PFTC
    | mavftc.MAVFTC_CAPABILITY_COMPENSATION
    | mavftc.MAVFTC_CAPABILITY_PARKING
)

#: FTC_COMPENSATION.rotor_effectiveness holds this many rotors
_MAX_ROTORS = array_length(mavftc.MAVLink_ftc_compensation_message, "rotor_effectiveness")
_PHASE_FOR = {Hold: mavftc.MAVFTC_PARKING_HOLD, Land: mavftc.MAVFTC_PARKING_LAND,
              Disarm: mavftc.MAVFTC_PARKING_DISARM}


class SitlAdapter(CommandingAdapter):
    """Says actions to the project's SITL; see the module docstring for the mapping."""

    name = "sitl"
    capabilities = CAPABILITIES

    def __init__(self, autopilot: AutopilotIdentity, send: SendFn, commands: CommandChannel,
                 n_rotors: int, *, assume_accepted: bool = False) -> None:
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
        elif isinstance(action, Disarm):
            self.status.parking_phase = _PHASE_FOR[Disarm]
            self._try([(mavftc.MAV_CMD_COMPONENT_ARM_DISARM, (0.0,))], now_s, action.command_id,
                      done_phase=mavftc.MAVFTC_PARKING_DONE)
        else:
            self.status.notes.append(f"sitl adapter: no MAVLink for action {type(action).__name__}")

    def stream(self, t_boot_ms: int, now_s: float) -> None:
        """Once per telemetry sample: refresh the compensation the SITL holds."""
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
    return SitlAdapter(autopilot, link.send, link.commands, link.profile.n_rotors,
                       assume_accepted=assume_accepted)


def _is_project_sitl(version: Any) -> bool:
    return is_project_sitl(version.flight_custom_version)


PLUGIN = AutopilotPlugin(name="sitl", by_version=_is_project_sitl, make_adapter=_make_adapter)

__all__ = ["CAPABILITIES", "PLUGIN", "SitlAdapter"]
