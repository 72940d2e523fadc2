"""The monitor-only plugin: for an autopilot no other plugin recognises, and ``--adapter none``.

Owns: :class:`MonitorOnlyAdapter` (detects, estimates, isolates; commands nothing, and its
capabilities say so) and :data:`PLUGIN`, the fallback of :mod:`companion.adapters.registry`.
Must not touch: sockets, clocks, decisions, or ``sitl``.

An autopilot nobody recognises is a real one of unknown habits: its landed state is not trusted
for the moment of contact, so the link judges ground contact itself (as for ArduPilot and PX4).
Its motor model is the profile's; nothing is asked of it.
"""

from __future__ import annotations

from typing import Any

from companion.adapters.base import (
    AckQueue,
    Adapter,
    AdapterStatus,
    AutopilotIdentity,
    CommandOutcome,
    ack_result,
)
from companion.adapters.plugin import AutopilotPlugin
from companion.mavlink.dialect import mavftc
from companion.samples import CommandAck

#: What the companion can do without an autopilot that takes commands (or in a replay).
MONITOR_CAPABILITIES = (mavftc.MAVFTC_CAPABILITY_DETECTION | mavftc.MAVFTC_CAPABILITY_ESTIMATION
                        | mavftc.MAVFTC_CAPABILITY_ISOLATION)


class MonitorOnlyAdapter(AckQueue):
    """Detects, estimates and isolates; commands nothing (capabilities say so).

    The supervisor is told its commands were accepted, as in a dry run, so the events show what
    it would do; each action kind is noted once as not commanded.
    """

    name = "monitor"
    capabilities = MONITOR_CAPABILITIES

    def __init__(self, reason: str) -> None:
        self.status = AdapterStatus()
        self.reason = reason
        self._said: set[str] = set()
        self._acks: list[CommandAck] = []

    def apply(self, action: Any, t_boot_ms: int, now_s: float) -> None:
        kind = type(action).__name__
        if kind not in self._said:
            self._said.add(kind)
            self.status.notes.append(f"{kind} not commanded: {self.reason}")
        cid = getattr(action, "command_id", None)
        if cid is not None:
            self._acks.append(CommandAck(cid, ack_result(CommandOutcome.NOT_SENT, assume_accepted=True)))

    def stream(self, t_boot_ms: int, now_s: float) -> None:
        pass

    def on_link_lost(self) -> None:
        pass


def _make_adapter(autopilot: AutopilotIdentity, link: Any, assume_accepted: bool) -> Adapter:
    return MonitorOnlyAdapter(f"no plugin recognises MAV_AUTOPILOT {autopilot.autopilot} (monitoring only)")


PLUGIN = AutopilotPlugin(name="monitor", make_adapter=_make_adapter, judge_contact=True)

__all__ = ["MONITOR_CAPABILITIES", "PLUGIN", "MonitorOnlyAdapter"]
