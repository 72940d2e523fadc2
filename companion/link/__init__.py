"""The companion's MAVLink link: typed samples of one autopilot on its own clock.

The only companion package (with :mod:`companion.mavlink`) that touches pymavlink. Its modules,
by role: :mod:`.transport` (opening the connection, the read paths, the datagram split on the
project's framer), :mod:`.streams` (stream negotiation and check), :mod:`.assembly` (frames →
samples), :mod:`.omega` (PWM → ω²), :mod:`.ground` (the link's own contact judgement),
:mod:`.link` (the state machine and poll loop), :mod:`.records` (states, events, counters,
config). Must not touch: observers, severity, decisions, which autopilot this is (its plugin,
:mod:`companion.adapters`, says), or anything in ``sitl``.
"""

from companion.link.link import HEARTBEAT_PERIOD_S, Link, PluginChoice
from companion.link.records import (
    COMPANION_COMPONENT_ID,
    DEFAULT_HEARTBEAT_TIMEOUT_S,
    LinkConfig,
    LinkError,
    LinkEvent,
    LinkState,
    LinkStats,
    PollResult,
)
from companion.link.transport import is_tlog, open_connection

__all__ = ["COMPANION_COMPONENT_ID", "DEFAULT_HEARTBEAT_TIMEOUT_S", "HEARTBEAT_PERIOD_S", "Link",
           "LinkConfig",
           "LinkError", "LinkEvent", "LinkState", "LinkStats", "PluginChoice", "PollResult",
           "is_tlog", "open_connection"]
