"""What the link reports and how it is configured: its states, events, counters and config.

Owns: :class:`LinkState`, :class:`LinkEvent`, :class:`LinkStats`, :class:`PollResult`,
:class:`LinkConfig` and the link's typed error. Must not touch: sockets, pymavlink, samples'
contents (plain records, shared by the link's modules).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Any

from companion.contact import ContactConfig
from companion.mavlink.dialect import mavftc
from companion.samples import Sample

#: The companion's own identity on the link (DESIGN.md "Protocol").
COMPANION_COMPONENT_ID = mavftc.MAV_COMP_ID_ONBOARD_COMPUTER  # 191
#: The companion's system id unless told otherwise (``--sysid``): the vehicle's own.
DEFAULT_SYSTEM_ID = 1
#: No HEARTBEAT from the autopilot for this long: the link is lost (even if telemetry flows).
DEFAULT_HEARTBEAT_TIMEOUT_S = 3.0
#: No frame at all of the autopilot's ids (heartbeat or telemetry) for this long: the link is
#: lost. Below 2 s so that a killed autopilot is reported within 2 s of wall time (one poll's
#: slack included); telemetry at tens of Hz keeps it far from a false loss on a lossy link.
DEFAULT_SILENCE_TIMEOUT_S = 1.8
#: Telemetry arriving out of order by up to this much autopilot time is put back in order
#: (``reorder_window_ms``, ``--reorder-window-ms``; 0: never). The buffer opens at the first
#: out-of-order telemetry message only: an in-order link pays no latency; a jittery one pays the
#: window on every sample from then on. 80 ms covers 20 ms ± 50 ms of delay.
DEFAULT_REORDER_WINDOW_MS = 80

MS_PER_S = 1000.0
US_PER_S = 1e6
US_PER_MS = 1000


class LinkError(ConnectionError):
    """The connection could not be opened or used."""


class LinkState(enum.Enum):
    WAITING = "waiting"  # no autopilot heartbeat seen yet
    CONNECTED = "connected"
    LOST = "lost"  # autopilot heartbeat missing for heartbeat_timeout_s


@dataclass(frozen=True)
class LinkEvent:
    """Something the link noticed, stamped with the newest autopilot time known.

    kind: ``link`` (detail ``state``: connected / lost / reconnected), ``gap`` (``gap_ms``,
    ``expected_ms``), ``reboot`` (autopilot time went backwards), ``stream`` (``message``,
    ``status``: ok / requested / missing / slow, ``rate_hz``), ``plugin`` (``name``, ``by``:
    heartbeat / version / unidentified: the autopilot's plugin was chosen).
    """

    kind: str
    t_boot_ms: int
    detail: dict[str, Any] = field(default_factory=dict)


@dataclass
class LinkStats:
    """Counters; every dropped message is counted under exactly one reason."""

    messages_in: int = 0
    messages_out: int = 0
    samples: int = 0
    duplicate: int = 0
    out_of_order: int = 0
    late: int = 0
    non_finite: int = 0
    incomplete: int = 0  # a frame with no position or actuator data recent enough
    not_autopilot: int = 0  # telemetry from another system/component, or before the autopilot was found
    while_lost: int = 0
    not_decoded: int = 0  # UDP messages the link does not use (logged to the tlog, not decoded)
    unknown: int = 0  # unparseable or not in the mavftc dialect (e.g. ardupilotmega-only ids)
    gaps: int = 0
    gap_ms_total: int = 0
    reboots: int = 0
    reconnects: int = 0
    #: Frames with the autopilot's ids from another source address (``bind_source``), dropped.
    foreign_source: int = 0
    #: Packets the signature verifier refused (unsigned, bad signature, replayed, too old, malformed).
    signing_dropped: int = 0
    #: Messages from the autopilot with a field outside its rules (docs/companion.md "Input rules").
    invalid_field: int = 0
    #: HEARTBEATs that cannot be an autopilot's (system 0, a MAV_TYPE / MAV_AUTOPILOT not in the enum).
    invalid_heartbeat: int = 0
    #: Samples put back in order by the reorder buffer (kept, not dropped).
    reordered: int = 0
    #: Polls that ended at their input time budget with input possibly still waiting.
    input_budget_hits: int = 0

    @property
    def dropped_samples(self) -> int:
        return self.duplicate + self.out_of_order + self.non_finite + self.incomplete


class PollResult:
    """What one :meth:`~companion.link.Link.poll` gave. A plain slots class: one is made per poll
    (a dataclass with three ``default_factory`` lists costs ~3× as much to build)."""

    __slots__ = ("samples", "events", "messages")

    def __init__(self) -> None:
        self.samples: list[Sample] = []
        self.events: list[LinkEvent] = []
        #: Non-telemetry messages from the autopilot the caller may want (COMMAND_ACK,
        #: STATUSTEXT, EXTENDED_SYS_STATE, HEARTBEAT ...), in arrival order.
        self.messages: list[Any] = []


@dataclass(frozen=True)
class LinkConfig:
    source_system: int = DEFAULT_SYSTEM_ID
    source_component: int = COMPANION_COMPONENT_ID
    heartbeat_timeout_s: float = DEFAULT_HEARTBEAT_TIMEOUT_S
    silence_timeout_s: float = DEFAULT_SILENCE_TIMEOUT_S
    dry_run: bool = False
    #: Rate asked for each telemetry stream (SET_MESSAGE_INTERVAL) when it arrives slower.
    stream_rate_hz: float = 100.0
    #: A stream arriving at less than this fraction of stream_rate_hz is requested (and, after
    #: the check window, reported as slow).
    stream_ok_fraction: float = 0.8
    stream_check_window_s: float = 2.0
    #: An autopilot no plugin recognises by HEARTBEAT is asked for AUTOPILOT_VERSION; without an
    #: answer within this long (link clock) it is monitored only. Covers the command's retries.
    identify_timeout_s: float = 3.0
    #: Position / actuator data older than this (autopilot time) does not make a sample.
    max_hold_ms: int = 100
    #: A step in sample time beyond this many nominal periods is a gap.
    gap_factor: float = 3.0
    #: Autopilot time jumping back by more than this is a reboot, not an out-of-order sample.
    reboot_backstep_ms: int = 5000
    target_system: int | None = None  # lock onto this system id only (None: first autopilot)
    #: Telemetry stamped up to this much older than the newest seen is put back in order (0: off).
    reorder_window_ms: int = DEFAULT_REORDER_WINDOW_MS
    #: After the autopilot's first HEARTBEAT, take its ids only from that source address (UDP).
    bind_source: bool = False
    #: The MAVLink 2 signing key (companion.mavlink.signing): everything sent is signed and only
    #: verified packets are used. None: no signing. Its repr hides the value.
    signing_key: bytes | None = field(default=None, repr=False)
    baud: int = 57600
    #: The contact rule's thresholds (the bounds file's ``[observer.contact]``, as the observers').
    contact: ContactConfig = field(default_factory=ContactConfig)


__all__ = ["COMPANION_COMPONENT_ID", "DEFAULT_HEARTBEAT_TIMEOUT_S", "DEFAULT_REORDER_WINDOW_MS",
           "DEFAULT_SILENCE_TIMEOUT_S", "DEFAULT_SYSTEM_ID", "LinkConfig",
           "LinkError", "LinkEvent", "LinkState", "LinkStats", "PollResult"]
