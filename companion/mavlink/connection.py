"""Opening a pymavlink connection that speaks the project dialect, bound per connection.

Owns: the one way both sides (the companion's link, the SITL's endpoint, tools and tests) make a
pymavlink ``mavutil`` connection parse and encode :mod:`companion.mavlink.dialect.mavftc` as
MAVLink 2. Must not touch: pymavlink's module globals (``mavutil.mavlink``,
``mavutil.current_dialect``) or the process environment (``MAVLINK20``), sockets' options, message
semantics, or anything of the companion's flight stack or the simulator.

Why per connection: ``mavutil.mavlink_connection(..., dialect=...)`` only finds dialects inside
pymavlink's own package, and ``mavutil.set_dialect`` rewrites the module global every connection
in the process is built from. A connection's parser and encoder are its ``mav`` attribute, so
replacing that one object is enough; the rest of the connection (``recv_msg``, ``recv_match``,
``messages``, a tlog's record stamps) keeps working and decodes the project's messages.

MAVLink 2 without ``MAVLINK20``: mavutil builds its first parser from the module global, which is
MAVLink 1 unless ``MAVLINK20`` was set before pymavlink was imported, and on the first MAVLink 2
byte it would set that variable for the whole process and swap in its own dialect. A bound
connection says it is on MAVLink 2 already and has seen its first byte, so that never happens.
"""

from __future__ import annotations

from typing import Any

from companion.mavlink.dialect import mavftc

#: What mavutil compares its protocol version with (``mavfile.WIRE_PROTOCOL_VERSION``).
WIRE_PROTOCOL_V2 = "2.0"


def new_parser(conn: Any = None, source_system: int = 0, source_component: int = 0) -> Any:
    """A project-dialect ``MAVLink`` object with robust parsing (bad bytes give BAD_DATA, never an
    exception); ``conn`` is where its ``send`` writes (None: a parser that never sends)."""
    mav = mavftc.MAVLink(conn, srcSystem=source_system, srcComponent=source_component)
    mav.robust_parsing = True
    return mav


def bind_dialect(conn: Any, source_system: int, source_component: int) -> Any:
    """Make an open ``mavutil`` connection parse and encode the project dialect as MAVLink 2.

    Messages it sends carry ``source_system`` / ``source_component``. Returns ``conn``.
    """
    conn.mav = new_parser(conn, source_system, source_component)
    conn.robust_parsing = True
    conn.WIRE_PROTOCOL_VERSION = WIRE_PROTOCOL_V2
    conn.first_byte = False
    return conn


def open_connection(device: str, source_system: int, source_component: int, *, baud: int = 57600,
                    autoreconnect: bool = True) -> Any:
    """``mavutil.mavlink_connection(device)`` bound to the project dialect (:func:`bind_dialect`).

    ``device`` is any mavutil connection string (``udpin:``, ``udpout:``, ``tcp:``, ``tcpin:``, a
    serial port, a ``.tlog`` path). Raises what mavutil raises for a device it cannot open
    (``OSError``, ``ValueError``); callers translate those into their own typed errors.
    """
    from pymavlink import mavutil  # ~0.3 s: only when a connection is opened

    conn = mavutil.mavlink_connection(device, baud=baud, source_system=source_system,
                                      source_component=source_component, autoreconnect=autoreconnect)
    return bind_dialect(conn, source_system, source_component)


def is_bound(conn: Any) -> bool:
    """Whether ``conn`` parses the project dialect (a pymavlink change could silently undo it)."""
    return isinstance(getattr(conn, "mav", None), mavftc.MAVLink)


__all__ = ["WIRE_PROTOCOL_V2", "bind_dialect", "is_bound", "new_parser", "open_connection"]
