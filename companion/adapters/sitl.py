"""Adapter for the project's own SITL autopilot (``python -m sitl serve``).

Owns: how the supervisor's actions are said to the project's SITL. Must not touch: sockets,
clocks, decisions, or the ``sitl`` package (the companion never imports it; this adapter only
speaks the MAVLink the SITL documents).

- Compensate (AFTA) → FTC_COMPENSATION (strategy AFTC, offsets and per-rotor effectiveness),
  streamed at the telemetry rate (one per sample) so that a lost message is replaced within one
  period and the SITL's hold-last-value never runs on an old estimate for long.
- UsePftc (PFTA) → FTC_COMPENSATION strategy PFTC (zero offsets), streamed likewise.
- Hold → MAV_CMD_DO_SET_STANDARD_MODE(POSITION_HOLD); if refused, MAV_CMD_NAV_LOITER_UNLIM.
- Land → MAV_CMD_NAV_LAND. Disarm → MAV_CMD_COMPONENT_ARM_DISARM(0).
- Compensation stays on through parking (the supervisor keeps sending Compensate).
"""

from __future__ import annotations

from typing import Any

from companion.adapters.base import (
    AdapterStatus,
    AutopilotIdentity,
    CommandChannel,
    CommandOutcome,
    SendFn,
)
from companion.dialect import mavftc

CAPABILITIES = (
    mavftc.MAVFTC_CAPABILITY_DETECTION
    | mavftc.MAVFTC_CAPABILITY_ESTIMATION
    | mavftc.MAVFTC_CAPABILITY_ISOLATION
    | mavftc.MAVFTC_CAPABILITY_PFTC
    | mavftc.MAVFTC_CAPABILITY_COMPENSATION
    | mavftc.MAVFTC_CAPABILITY_PARKING
)

_MAX_ROTORS = 8


class SitlAdapter:
    """Says actions to the project's SITL; see the module docstring for the mapping."""

    name = "sitl"
    capabilities = CAPABILITIES

    def __init__(self, autopilot: AutopilotIdentity, send: SendFn, commands: CommandChannel,
                 n_rotors: int) -> None:
        self.autopilot = autopilot
        self._send = send
        self._commands = commands
        self._n_rotors = n_rotors
        self.status = AdapterStatus()
        self._stream_strategy = mavftc.MAVFTC_STRATEGY_NONE
        self._u_offset: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
        self._effectiveness: tuple[float, ...] = (1.0,) * n_rotors
        self._clear_pending = False
        self.compensation_sent = 0

    # -- actions ---------------------------------------------------------------------
    def apply(self, action: Any, t_boot_ms: int, now_s: float) -> None:
        kind = type(action).__name__
        if kind == "Compensate":
            self._u_offset = tuple(float(v) for v in action.u_offset)  # type: ignore[assignment]
            eff = tuple(float(v) for v in action.effectiveness) if getattr(action, "effectiveness", None) \
                else (1.0,) * self._n_rotors
            self._effectiveness = eff
            parking = self.status.parking_phase != mavftc.MAVFTC_PARKING_NONE
            self._stream_strategy = mavftc.MAVFTC_STRATEGY_PARKING if parking else mavftc.MAVFTC_STRATEGY_AFTC
            self.status.strategy = self._stream_strategy
        elif kind == "UsePftc":
            self._u_offset = (0.0, 0.0, 0.0, 0.0)
            self._effectiveness = (1.0,) * self._n_rotors
            self._stream_strategy = mavftc.MAVFTC_STRATEGY_PFTC
            self.status.strategy = self._stream_strategy
        elif kind in ("ClearCompensation", "Normal", "NoAction"):
            self._u_offset = (0.0, 0.0, 0.0, 0.0)
            self._effectiveness = (1.0,) * self._n_rotors
            self._stream_strategy = mavftc.MAVFTC_STRATEGY_NONE
            self.status.strategy = self._stream_strategy
            self._clear_pending = True
        elif kind == "Hold":
            self._parking(mavftc.MAVFTC_PARKING_HOLD)
            self._command(mavftc.MAV_CMD_DO_SET_STANDARD_MODE, (mavftc.MAV_STANDARD_MODE_POSITION_HOLD,),
                          now_s, on_done=lambda r: self._hold_fallback(r, now_s))
        elif kind == "Land":
            self._parking(mavftc.MAVFTC_PARKING_LAND)
            self._command(mavftc.MAV_CMD_NAV_LAND, (), now_s, on_done=self._parking_result)
        elif kind == "Disarm":
            self._parking(mavftc.MAVFTC_PARKING_DISARM)
            force = 21196.0 if getattr(action, "force", False) else 0.0
            self._command(mavftc.MAV_CMD_COMPONENT_ARM_DISARM, (0.0, force), now_s,
                          on_done=self._disarm_result)
        else:
            self.status.notes.append(f"sitl adapter: no MAVLink for action {kind}")

    def stream(self, t_boot_ms: int, now_s: float) -> None:
        """Once per telemetry sample: refresh the compensation the SITL holds."""
        if self._stream_strategy == mavftc.MAVFTC_STRATEGY_NONE and not self._clear_pending:
            return
        self._clear_pending = False
        n = min(self._n_rotors, _MAX_ROTORS)
        eff = list(self._effectiveness[:n]) + [0.0] * (_MAX_ROTORS - n)
        msg = mavftc.MAVLink_ftc_compensation_message(
            int(t_boot_ms) & 0xFFFFFFFF, self.autopilot.system_id, self.autopilot.component_id,
            self._stream_strategy, list(self._u_offset), min(self._n_rotors, _MAX_ROTORS), eff,
        )
        if self._send(msg):
            self.compensation_sent += 1

    def on_link_lost(self) -> None:
        # Nothing to withdraw: the SITL keeps the last compensation, which is the safest thing to
        # keep while blind; streaming resumes on the next sample after reconnecting.
        pass

    # -- helpers ---------------------------------------------------------------------
    def _command(self, command_id: int, params: tuple[float, ...], now_s: float, on_done: Any = None) -> None:
        self._commands.submit(command_id, params, self.autopilot.system_id, self.autopilot.component_id,
                              now_s, on_done=on_done)

    def _parking(self, phase: int) -> None:
        self.status.parking_phase = phase
        if self._stream_strategy == mavftc.MAVFTC_STRATEGY_AFTC:
            self._stream_strategy = mavftc.MAVFTC_STRATEGY_PARKING
        self.status.strategy = mavftc.MAVFTC_STRATEGY_PARKING

    def _hold_fallback(self, result: CommandOutcome, now_s: float) -> None:
        if result in (CommandOutcome.DENIED, CommandOutcome.UNSUPPORTED, CommandOutcome.FAILED):
            self._command(mavftc.MAV_CMD_NAV_LOITER_UNLIM, (), now_s, on_done=self._parking_result)
        else:
            self._parking_result(result)

    def _parking_result(self, result: CommandOutcome) -> None:
        if result is not CommandOutcome.ACCEPTED:
            self.status.parking_phase = mavftc.MAVFTC_PARKING_FAILED

    def _disarm_result(self, result: CommandOutcome) -> None:
        self.status.parking_phase = (mavftc.MAVFTC_PARKING_DONE if result is CommandOutcome.ACCEPTED
                                     else mavftc.MAVFTC_PARKING_FAILED)
