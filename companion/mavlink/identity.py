"""How the project's own SITL autopilot names itself on a link, for both sides.

Owns: the SITL's signature in AUTOPILOT_VERSION (what the SITL writes, what the companion reads
to recognise it). Must not touch: anything else of either side. Why a signature: the SITL's
HEARTBEAT says MAV_AUTOPILOT_GENERIC, which any autopilot without an id of its own says too, so
only something the SITL says about itself may make the companion send it the project's
commands (FTC_COMPENSATION).
"""

from __future__ import annotations

from collections.abc import Sequence

#: AUTOPILOT_VERSION.flight_custom_version (8 bytes, "commonly the first 8 bytes of the git hash")
#: of the project's SITL: ASCII ``mavftc``, zero-padded.
SITL_FLIGHT_CUSTOM_VERSION: tuple[int, ...] = tuple(b"mavftc\0\0")


def is_project_sitl(flight_custom_version: Sequence[int] | bytes) -> bool:
    """Whether an AUTOPILOT_VERSION's ``flight_custom_version`` is the project SITL's signature."""
    return tuple(flight_custom_version) == SITL_FLIGHT_CUSTOM_VERSION


__all__ = ["SITL_FLIGHT_CUSTOM_VERSION", "is_project_sitl"]
