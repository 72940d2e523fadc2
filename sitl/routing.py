"""Routing between the SITL's links, as ArduPilot routes: who a message is for, and where it goes on.

Owns: the addressing rules — a message is ours when it targets our system and component (or is
broadcast), for others when it targets a system or component seen on another link — and
forwarding its bytes unchanged to every other link where its target was seen (or to all links
when broadcast). Must not touch: what messages mean (the endpoint dispatches those that are
ours), the sockets (:mod:`sitl.links` writes), pacing.
"""

from __future__ import annotations

from typing import Any

from sitl.links import Link

#: target_system / target_component 0: every system / every component
BROADCAST = 0


def seen_target(link: Link, tsys: int, tcomp: int) -> bool:
    """Whether a message for (tsys, tcomp) has somewhere to go on ``link``."""
    if tcomp == BROADCAST:
        return any(s == tsys for s, _ in link.seen)
    return (tsys, tcomp) in link.seen


class Router:
    """The routing table of one autopilot (``sysid``, ``compid``) over its links."""

    def __init__(self, links: list[Link], sysid: int, compid: int) -> None:
        self.links = links
        self.sysid = sysid
        self.compid = compid

    def for_us(self, tsys: int, tcomp: int) -> bool:
        """Whether a message with these targets is ours to handle (ours alone, or broadcast)."""
        if tsys == BROADCAST:
            return True
        return tsys == self.sysid and tcomp in (BROADCAST, self.compid)

    def routable(self, origin: Link, tsys: int, tcomp: int) -> bool:
        return any(o is not origin and seen_target(o, tsys, tcomp) for o in self.links)

    def route(self, origin: Link, msg: Any, tsys: int, tcomp: int) -> None:
        """Forward to every other link where the target was seen (or everywhere if broadcast)."""
        if len(self.links) < 2:
            return
        if tsys == self.sysid and tcomp in (BROADCAST, self.compid):
            return  # for us alone
        buf = None
        for other in self.links:
            if other is origin:
                continue
            if tsys == BROADCAST or seen_target(other, tsys, tcomp):
                if buf is None:
                    buf = bytes(msg.get_msgbuf())
                other.write_raw(buf)


__all__ = ["BROADCAST", "Router", "seen_target"]
