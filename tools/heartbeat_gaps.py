"""``python -m tools.heartbeat_gaps FILE.tlog``: how regularly one sender's HEARTBEATs went out.

Owns: reading a ``.tlog`` with the project's framer and reporting the gaps between the
HEARTBEATs of one (system, component) by the tlog's record stamps (the wall time the recorder
wrote them: for the companion's own ``--tlog``, the moment each was sent). A receiver's view of
the same heartbeats (``tools.fuzz``'s "max heartbeat gap") adds its own scheduling delays; this
is the sender's. Must not touch: the processes (it reads a file).

Usage: ``python -m tools.heartbeat_gaps FILE.tlog [--sender SYS:COMP] [--over S]`` (default the
companion: 1:191); exit 1 when the file holds fewer than two of its HEARTBEATs.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path

from companion.mavlink.dialect import mavftc
from companion.mavlink.framer import iter_tlog

US_PER_S = 1e6
#: the companion's ids unless told (system 1, MAV_COMP_ID_ONBOARD_COMPUTER)
DEFAULT_SENDER = (1, mavftc.MAV_COMP_ID_ONBOARD_COMPUTER)
#: gaps longer than this are counted [s]: the heartbeat period (1 s) and a tenth
DEFAULT_OVER_S = 1.1


@dataclass(frozen=True)
class Gaps:
    heartbeats: int
    longest_s: float
    longest_at_s: float  # when the longest began, from the first heartbeat
    over: int


def heartbeat_gaps(data: bytes, sender: tuple[int, int] = DEFAULT_SENDER,
                   over_s: float = DEFAULT_OVER_S) -> Gaps | None:
    """The gaps between ``sender``'s HEARTBEATs in a tlog's bytes (None: fewer than two)."""
    stamps = [r.t_usec / US_PER_S for r in iter_tlog(data)
              if r.packet.msg_id == mavftc.MAVLINK_MSG_ID_HEARTBEAT
              and (r.packet.sysid, r.packet.compid) == sender]
    if len(stamps) < 2:
        return None
    gaps = [b - a for a, b in zip(stamps, stamps[1:], strict=False)]
    i = max(range(len(gaps)), key=gaps.__getitem__)
    return Gaps(len(stamps), gaps[i], stamps[i] - stamps[0], sum(g > over_s for g in gaps))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.heartbeat_gaps", description=__doc__.split("\n")[0])
    ap.add_argument("tlog", type=Path)
    ap.add_argument("--sender", default=f"{DEFAULT_SENDER[0]}:{DEFAULT_SENDER[1]}", metavar="SYS:COMP")
    ap.add_argument("--over", type=float, default=DEFAULT_OVER_S, metavar="S")
    args = ap.parse_args(argv)
    try:
        sys_s, comp_s = args.sender.split(":")
        sender = (int(sys_s), int(comp_s))
    except ValueError:
        ap.error(f"--sender {args.sender!r}: expected SYS:COMP")
    g = heartbeat_gaps(args.tlog.read_bytes(), sender, args.over)
    if g is None:
        print(f"{args.tlog}: fewer than two HEARTBEATs of {args.sender}", file=sys.stderr)
        return 1
    print(f"{args.tlog}: {g.heartbeats} HEARTBEATs of {args.sender}, longest gap {g.longest_s:.3f} s "
          f"(from {g.longest_at_s:.1f} s), {g.over} gaps over {args.over:g} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
