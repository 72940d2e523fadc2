"""companion.mavlink.connection: the dialect bound per connection, nothing process-wide changed."""

from __future__ import annotations

import os
import struct
import subprocess
import sys
import textwrap
from pathlib import Path

from companion.mavlink import connection
from companion.mavlink.dialect import mavftc

REPO = Path(__file__).resolve().parents[2]

# In a fresh interpreter with no MAVLINK20: other tests of this process may have imported
# pymavlink already, and the point is what a first import and first connection do.
_SCRIPT = textwrap.dedent("""
    import os, sys, time
    from companion.mavlink.connection import open_connection
    from companion.mavlink.dialect import mavftc
    from pymavlink import mavutil
    global_before = mavutil.mavlink
    rx = open_connection("udpin:127.0.0.1:0", 1, 1)
    port = rx.port.getsockname()[1]
    tx = open_connection(f"udpout:127.0.0.1:{port}", 7, 191)
    tx.mav.send(mavftc.MAVLink_ftc_status_message(
        1234, 2, 1, 1, 3, 2, 1, 0, [0.5, 0.0, 0.0, 0.0], 1.5, 4, [0.0] * 8))
    end = time.monotonic() + 5.0
    msg = None
    while msg is None and time.monotonic() < end:
        msg = rx.recv_match(type="FTC_STATUS", blocking=True, timeout=0.2)
    assert msg is not None, "no FTC_STATUS received"
    assert msg.get_srcSystem() == 7 and msg.get_srcComponent() == 191
    assert msg.time_boot_ms == 1234 and msg.isolated_rotor == 3
    assert msg.get_msgbuf()[0] == 0xFD, "not MAVLink 2"
    assert mavutil.mavlink is global_before, "mavutil.mavlink was rebound"
    assert "MAVLINK20" not in os.environ, "MAVLINK20 set"
    assert isinstance(rx.mav, mavftc.MAVLink) and isinstance(tx.mav, mavftc.MAVLink)
    print("ok")
""")


def test_a_bound_udp_pair_speaks_the_dialect_and_leaves_pymavlink_globals_alone() -> None:
    env = {k: v for k, v in os.environ.items() if k != "MAVLINK20"}
    r = subprocess.run([sys.executable, "-c", _SCRIPT], cwd=REPO, env=env, capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "ok"


def test_a_tlog_is_read_with_the_dialect_and_its_record_stamps(tmp_path: Path) -> None:
    mav = connection.new_parser(None, 1, 1)
    path = tmp_path / "x.tlog"
    stamps_us = (1_700_000_000_000_000, 1_700_000_000_250_000)
    with path.open("wb") as f:
        for i, t_us in enumerate(stamps_us):
            pkt = mavftc.MAVLink_ftc_compensation_message(10 * i, 1, 1, 2, [0.0] * 4, 4, [1.0] * 8).pack(mav)
            f.write(struct.pack(">Q", t_us) + bytes(pkt))
    conn = connection.open_connection(str(path), 255, 0)
    assert connection.is_bound(conn)
    got = []
    while (m := conn.recv_match(type="FTC_COMPENSATION")) is not None:
        got.append((m.time_boot_ms, round(m._timestamp * 1e6)))
    conn.close()
    assert got == [(0, stamps_us[0]), (10, stamps_us[1])]


def test_bind_dialect_replaces_a_foreign_parser() -> None:
    class Conn:
        mav = object()
        first_byte = True
        WIRE_PROTOCOL_VERSION = "1.0"

    c = connection.bind_dialect(Conn(), 3, 4)
    assert connection.is_bound(c)
    assert (c.mav.srcSystem, c.mav.srcComponent) == (3, 4)
    assert c.WIRE_PROTOCOL_VERSION == connection.WIRE_PROTOCOL_V2 and c.first_byte is False
    assert c.mav.robust_parsing
    assert not connection.is_bound(Conn())
