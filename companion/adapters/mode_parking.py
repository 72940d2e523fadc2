"""Parking through flight modes: the commanding shared by the plugins of autopilots that take no
mixer compensation (ArduPilot, PX4).

Owns: :class:`ModeParkingAdapter` (stream and motor-parameter requests at start, parking as
ordered alternatives of mode commands, the disarm rule (waiting for an autopilot that disarms by
itself after landing), the honest refusal of AFTC/PFTC and of the rotor-loss landing) and the
view of the link it needs (:class:`LinkView`). Must not touch: sockets, clocks, decisions, the
observers, pymavlink's connection layer (messages go out through the link's
:class:`~companion.adapters.base.CommandChannel`), or ``sitl``. What differs per autopilot (its
stream table, parameter names, hold and land commands) is its plugin module's.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, Protocol

from companion.adapters.base import (
    AdapterStatus,
    AutopilotIdentity,
    CommandChannel,
    CommandingAdapter,
    CommandOutcome,
    ack_result,
)
from companion.adapters.plugin import AutopilotPlugin
from companion.mavlink.dialect import mavftc
from companion.samples import CommandAck
from companion.supervisor import Compensate, Disarm, Hold, Land, RotorLossLand, SetStrategy, Strategy

#: What both ArduPilot and PX4 really accept from a companion (no compensation, no PFTC, and no
#: MAVFTC_CAPABILITY_ROTOR_LOSS_LANDING: neither has a mode that flies on three rotors, so a lost
#: rotor is parked, which they cannot survive either; docs/rotor_loss.md).
MODE_ADAPTER_CAPABILITIES = (
    mavftc.MAVFTC_CAPABILITY_DETECTION
    | mavftc.MAVFTC_CAPABILITY_ESTIMATION
    | mavftc.MAVFTC_CAPABILITY_ISOLATION
    | mavftc.MAVFTC_CAPABILITY_PARKING
)

#: MAV_CMD_COMPONENT_ARM_DISARM param2 that forces a disarm (ArduPilot and PX4 alike).
FORCE_DISARM_MAGIC = 21196.0
#: How long fault parking's disarm waits for an autopilot that disarms by itself after landing
#: (:meth:`ModeParkingAdapter._disarms_itself`) before it sends a disarm: ArduCopter's land
#: detector needs 1 s of landed conditions (LAND_DETECTOR_TRIGGER_SEC), measured 1.7-2.1 s after
#: the companion's touchdown on its SITL; below the supervisor's 10 s acknowledgement timeout [s].
OWN_DISARM_WAIT_S = 5.0


class LinkView(Protocol):
    """What an adapter reads from the link (duck-typed: :class:`companion.link.Link` fits)."""

    commands: CommandChannel
    armed: bool
    landed_state: int
    custom_mode: int

    @property
    def now_s(self) -> float: ...

    def request_stream_rates(self, rates_hz: Mapping[int, float], now_s: float) -> None: ...

    def send(self, msg: Any) -> bool: ...


class ModeParkingAdapter(CommandingAdapter):
    """Parking through flight modes, stream requests and honest refusals; see the module docstring.

    Subclasses say how a hold and a land are commanded (:meth:`_hold_commands`,
    :meth:`_land_commands`: ordered alternatives, each tried when the one before is refused).
    """

    name = "mode"
    capabilities = MODE_ADAPTER_CAPABILITIES
    autopilot_name = "autopilot"
    streams_hz: Mapping[int, float] = {}
    #: Motor-model parameters read at start (PARAM_REQUEST_READ); the answers arrive as
    #: PARAM_VALUE for :class:`companion.autopilot_params.ParamCollector`.
    param_names: tuple[str, ...] = ()
    #: What the start-up note says of mixer compensation.
    compensation_note = ("no mixer compensation (no MAVLink interface for it): an AFTA-level fault is "
                         "handled by parking")

    def __init__(self, autopilot: AutopilotIdentity, link: LinkView, *, assume_accepted: bool = False,
                 request_streams: bool = True) -> None:
        self.autopilot = autopilot
        self._link = link
        self._commands = link.commands
        #: Dry run / replay: nothing is sent; the supervisor is told commands were accepted so
        #: the log shows the whole decision sequence it would have run.
        self._assume_accepted = assume_accepted
        self.status = AdapterStatus()
        self._acks: list[CommandAck] = []
        self._said: set[str] = set()
        #: a disarm waiting for the autopilot's own: (action id, when to send one after all)
        self._own_disarm: tuple[int, float] | None = None
        self.status.notes.append(f"{self.autopilot_name}: detection, estimation, isolation and fault "
                                 f"parking; {self.compensation_note}")
        if request_streams:
            self.request_streams(link.now_s)
            self.request_params()

    # -- streams -------------------------------------------------------------------------
    def request_streams(self, now_s: float) -> None:
        """Hand the link this autopilot's stream table: it asks for each stream at its rate
        (SET_MESSAGE_INTERVAL) and its stream check judges each against that rate."""
        self._link.request_stream_rates(self.streams_hz, now_s)

    def request_params(self, names: Sequence[str] | None = None) -> int:
        """PARAM_REQUEST_READ for each motor-model parameter (or ``names``); returns how many went out."""
        sent = 0
        for name in self.param_names if names is None else names:
            msg = mavftc.MAVLink_param_request_read_message(
                self.autopilot.system_id, self.autopilot.component_id, name.encode(), -1)
            sent += bool(self._link.send(msg))
        return sent

    # -- actions -------------------------------------------------------------------------
    def apply(self, action: Any, t_boot_ms: int, now_s: float) -> None:
        if isinstance(action, Compensate):
            self._say_once("compensate", f"{self.autopilot_name}: compensation not sent (no MAVLink "
                                         "interface for the motor mix)")
        elif isinstance(action, SetStrategy):
            if action.strategy in (Strategy.AFTC, Strategy.PFTC):
                self.status.notes.append(
                    f"{self.autopilot_name}: {action.strategy.name} refused: the autopilot's mixer "
                    "cannot be compensated over MAVLink; parking is the response to a fault it "
                    "cannot fly through")
                self._acks.append(CommandAck(action.command_id, ack_result(CommandOutcome.UNSUPPORTED)))
            else:
                # NONE or PARKING: the autopilot's own controller stays; parking's modes follow.
                self.status.strategy = int(action.strategy)
                self._acks.append(CommandAck(action.command_id, ack_result(CommandOutcome.ACCEPTED)))
        elif isinstance(action, Hold):
            self.status.parking_phase = mavftc.MAVFTC_PARKING_HOLD
            self._try(self._hold_commands(), now_s, action.command_id)
        elif isinstance(action, Land):
            self.status.parking_phase = mavftc.MAVFTC_PARKING_LAND
            self._try(self._land_commands(), now_s, action.command_id)
        elif isinstance(action, Disarm):
            self.status.parking_phase = mavftc.MAVFTC_PARKING_DISARM
            self._disarm(now_s, action.command_id)
        elif isinstance(action, RotorLossLand):
            # No MAVLink autopilot but the project's SITL flies a quadrotor on three rotors
            # (docs/rotor_loss.md): refused at once, so that the supervisor parks without waiting.
            self.status.notes.append(
                f"{self.autopilot_name}: rotor-loss landing refused: the autopilot has no such mode; "
                "parking instead")
            self._acks.append(CommandAck(action.command_id, ack_result(CommandOutcome.UNSUPPORTED)))
        else:
            self._say_once(type(action).__name__,
                           f"{self.autopilot_name}: no MAVLink for action {type(action).__name__}")

    def stream(self, t_boot_ms: int, now_s: float) -> None:
        """Once per sample: nothing is streamed to these autopilots (the link checks the streams);
        a disarm waiting for the autopilot's own is settled here."""
        if self._own_disarm is None:
            return
        action_id, send_at_s = self._own_disarm
        if not self._link.armed:
            self._own_disarm = None
            self.status.parking_phase = mavftc.MAVFTC_PARKING_DONE
            self._acks.append(CommandAck(action_id, ack_result(CommandOutcome.ACCEPTED)))
        elif now_s >= send_at_s:
            self._own_disarm = None
            self._send_disarm(now_s, action_id)

    def on_link_lost(self) -> None:
        # Nothing to withdraw: these autopilots run their own failsafes; commands in flight were
        # cancelled by the link and the supervisor re-issues them after the reconnect.
        pass

    # -- per autopilot -------------------------------------------------------------------
    def _hold_commands(self) -> list[tuple[int, tuple[float, ...]]]:
        raise NotImplementedError

    def _land_commands(self) -> list[tuple[int, tuple[float, ...]]]:
        raise NotImplementedError

    def _disarms_itself(self) -> bool:
        """True when the autopilot, in its present mode, disarms by itself once its own land
        detector is sure (and refuses a disarm before that): parking's disarm then waits for it."""
        return False

    # -- helpers -------------------------------------------------------------------------
    def _say_once(self, key: str, text: str) -> None:
        if key not in self._said:
            self._said.add(key)
            self.status.notes.append(text)

    def _disarm(self, now_s: float, action_id: int) -> None:
        link = self._link
        if not link.armed:
            # ArduCopter's LAND and PX4's land detector disarm by themselves: nothing to send.
            self.status.parking_phase = mavftc.MAVFTC_PARKING_DONE
            self._acks.append(CommandAck(action_id, ack_result(CommandOutcome.ACCEPTED)))
            return
        if self._disarms_itself() and not self._assume_accepted:
            self._own_disarm = (action_id, now_s + OWN_DISARM_WAIT_S)
            self._say_once("own_disarm", f"{self.autopilot_name}: disarm left to the autopilot's own "
                                         "land detector (it refuses one before it is sure)")
            return
        self._send_disarm(now_s, action_id)

    def _send_disarm(self, now_s: float, action_id: int) -> None:
        link = self._link

        def normal_done(result: CommandOutcome) -> None:
            # On the ground: the autopilot says so, or the vehicle lies flipped and still (PX4 keeps
            # reporting IN_AIR after a flip; see FlippedOnGround). Never force in the air.
            on_ground = (link.landed_state == mavftc.MAV_LANDED_STATE_ON_GROUND
                         or bool(getattr(link, "flipped_on_ground", False)))
            if result is CommandOutcome.ACCEPTED or result is CommandOutcome.NOT_SENT:
                if result is CommandOutcome.ACCEPTED:
                    self.status.parking_phase = mavftc.MAVFTC_PARKING_DONE
                self._report(action_id, result)
            elif result is CommandOutcome.NO_ACK or not on_ground:
                # Never force a disarm in the air: a flying vehicle would fall.
                self._report(action_id, result)
            else:
                self.status.notes.append(f"{self.autopilot_name}: disarm refused on the ground after "
                                         "landing: force-disarm")
                self._try([(mavftc.MAV_CMD_COMPONENT_ARM_DISARM, (0.0, FORCE_DISARM_MAGIC))], now_s,
                          action_id, done_phase=mavftc.MAVFTC_PARKING_DONE)

        self._send(mavftc.MAV_CMD_COMPONENT_ARM_DISARM, (0.0,), now_s, normal_done)


def mode_parking_plugin(name: str, heartbeat_autopilot: int, adapter: type[ModeParkingAdapter],
                        **fields: Any) -> AutopilotPlugin:
    """The plugin of an autopilot recognised by its HEARTBEAT.autopilot (``heartbeat_autopilot``,
    a MAV_AUTOPILOT value) whose adapter parks through modes; ``fields``: the rest of
    :class:`~companion.adapters.plugin.AutopilotPlugin`."""
    def by_heartbeat(autopilot: AutopilotIdentity) -> bool:
        return autopilot.autopilot == heartbeat_autopilot

    def make_adapter(autopilot: AutopilotIdentity, link: Any, assume_accepted: bool) -> ModeParkingAdapter:
        return adapter(autopilot, link, assume_accepted=assume_accepted)

    return AutopilotPlugin(name=name, by_heartbeat=by_heartbeat, make_adapter=make_adapter, **fields)


__all__ = ["FORCE_DISARM_MAGIC", "MODE_ADAPTER_CAPABILITIES", "OWN_DISARM_WAIT_S", "LinkView",
           "ModeParkingAdapter", "mode_parking_plugin"]
