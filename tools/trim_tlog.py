"""``python -m tools.trim_tlog``: cut the shared ArduPilot SITL / PX4 SIH recordings down to the
windows the tests replay, into ``tests/data/``.

Owns: which records of a full recording are kept (:data:`PLAN`: the link's set-up at the start of
the recording, then windows of flight, all on the autopilot's clock), writing those records, and
each trimmed folder's ``manifest.json`` (where every file came from, which windows it keeps, and
the source manifest's facts the tests assert). Must not touch: the records' bytes (a kept record
is the source's record, stamp and packet, byte for byte), the companion, the tests.

A .tlog is records of an 8-byte big-endian µs stamp and one MAVLink packet
(:func:`companion.mavlink.framer.iter_tlog`). Windows are given in the autopilot's
``time_boot_ms`` — the clock of the source manifests and of every event the companion writes, so
a trimmed file keeps the onsets and landmarks of its source unchanged — and are cut at ATTITUDE
records: the window ``[t0, t1)`` keeps every record from the first ATTITUDE stamped ``>= t0`` up
to, not including, the first ATTITUDE stamped ``>= t1`` (or the end). Everything the
recorder wrote in between stays, in order: heartbeats both ways, parameters, commands and their
acks, the simulator's truth records (the tests filter those themselves).

The set-up piece is a window from the start of the recording: the first heartbeats, the
parameter list the companion's motor model reads, the recorder's SET_MESSAGE_INTERVAL requests
and their acks. Between two pieces the recording jumps ahead, and a replay sees what a real
outage looks like: the recorder's stamps skip past the link's heartbeat timeout, the link is
declared lost and is reconnected at the next heartbeat (observers re-initialised, streams judged
afresh).

    python -m tools.trim_tlog --src ../shared/data --out tests/data
"""

from __future__ import annotations

import argparse
import hashlib
import json
import struct
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

from companion.mavlink.dialect import mavftc
from companion.mavlink.framer import STX_V2, V2_HEADER_LEN, Packet, iter_tlog

REPO = Path(__file__).resolve().parents[1]

MSG_HEARTBEAT = mavftc.MAVLINK_MSG_ID_HEARTBEAT
MSG_ATTITUDE = mavftc.MAVLINK_MSG_ID_ATTITUDE
MSG_EXTENDED_SYS_STATE = mavftc.MAVLINK_MSG_ID_EXTENDED_SYS_STATE
#: ATTITUDE's first field, time_boot_ms (uint32, little-endian), starts its payload
_TIME_BOOT_MS = struct.Struct("<I")
#: EXTENDED_SYS_STATE's payload: vtol_state (uint8), landed_state (uint8)
LANDED_STATE_BYTE = 1

#: A window of the autopilot's clock: [start_ms, end_ms).
Window = tuple[int, int]


class TrimError(ValueError):
    """A recording that cannot be cut as planned (no ATTITUDE in a window, a torn record)."""


@dataclass(frozen=True)
class Cut:
    """What one trimmed file keeps of its source, and why (written into the manifest)."""

    folder: str
    case: str
    windows_ms: tuple[Window, ...]
    why: str

    @property
    def file(self) -> str:
        return f"{self.case}.tlog"


#: End of the link's set-up in each folder's recordings (autopilot ms): ArduPilot's parameter
#: reads and SET_MESSAGE_INTERVAL acks are done by ~3.5 s, PX4's full parameter list and its
#: eight SET_MESSAGE_INTERVAL acks by ~3.6 s.
SETUP_END_MS = {"ardupilot-sitl": 3_600, "px4-sih": 3_700}

#: ArduPilot windows start on the ground, before arming: ArduPilot sends no LOCAL_POSITION_NED
#: before its EKF origin (41.6 s), so the set-up piece holds no sample, and a replay that met the
#: vehicle first in the air would judge its ground from the set-up's last "on the ground" report.
#: The motor faults start at 72 175 ms (hover from 52 152 ms); the fault-free flight gives the
#: link test its frames before the EKF origin, lift-off at 43 s, and the hover the calibration
#: (accepted at ~58 s) and the thrust checks read. PX4 reports position from boot, so its windows
#: start in the hover (see :func:`check_landed_state`); the fault starts at 40 180 ms and the
#: vehicle hits the ground 2.3 s later.
PLAN: tuple[Cut, ...] = (
    Cut("ardupilot-sitl", "nofault", ((0, SETUP_END_MS["ardupilot-sitl"]), (40_000, 76_000)),
        "EKF origin, lift-off, climb and 24 s of hover: the link's rates and frame counts, the "
        "motor model, the thrust calibration, no detection without a fault"),
    Cut("ardupilot-sitl", "m1_080", ((0, SETUP_END_MS["ardupilot-sitl"]), (42_000, 80_000)),
        "lift-off, 20 s of hover before the onset, 7.8 s after it: detection, isolation and the "
        "effectiveness 2-7 s after the onset"),
    Cut("ardupilot-sitl", "m2_050", ((0, SETUP_END_MS["ardupilot-sitl"]), (42_000, 77_000)),
        "lift-off, 20 s of hover before the onset, the saturating fault and the crash 3.5 s after it"),
    Cut("px4-sih", "px4_nofault", ((0, SETUP_END_MS["px4-sih"]), (25_000, 35_000)),
        "10 s of hover: PX4's actuator outputs, the sample clock, no detection without a fault"),
    Cut("px4-sih", "px4_m1_off", ((0, SETUP_END_MS["px4-sih"]), (33_000, 43_000)),
        "7 s of hover before the onset, the flip and the ground contact 2.3 s after it"),
)

#: Source manifest facts copied per file (the source's own words for the whole flight).
SOURCE_FACTS = {
    "ardupilot-sitl": ("motor", "mul", "sim_engine_fail_mask", "onset_time_boot_ms", "onset_detail",
                       "events", "outcome", "truth"),
    "px4-sih": ("time_boot_ms_range", "fault", "mode_changes", "statustext", "command_acks", "outcome"),
}


class Rec(NamedTuple):
    """One record's place in the recording and what the cut looks at."""

    start: int
    end: int
    msg_id: int
    source: tuple[int, int]  # (system, component) of the packet
    attitude_ms: int | None  # ATTITUDE's time_boot_ms, None for any other message
    landed_state: int | None  # EXTENDED_SYS_STATE's landed_state, None for any other message


def _payload(buf: bytes, p: Packet, size: int) -> bytes:
    """The first ``size`` bytes of a MAVLink 2 payload, zero-filled: MAVLink 2 cuts a payload's
    trailing zero bytes off (an ATTITUDE at t = 0 of a level, still vehicle is one byte long)."""
    start = p.start + V2_HEADER_LEN
    return (buf[start:start + min(size, buf[p.start + 1])] + bytes(size))[:size]


def records(buf: bytes) -> list[Rec]:
    """Every record of a recording, in order (the cuts read MAVLink 2 packets only: the recordings
    are all MAVLink 2)."""
    out: list[Rec] = []
    pos = 0
    for rec in iter_tlog(buf):
        p = rec.packet
        t = landed = None
        if buf[p.start] == STX_V2 and p.msg_id == MSG_ATTITUDE:
            t = _TIME_BOOT_MS.unpack(_payload(buf, p, _TIME_BOOT_MS.size))[0]
        elif buf[p.start] == STX_V2 and p.msg_id == MSG_EXTENDED_SYS_STATE:
            landed = _payload(buf, p, LANDED_STATE_BYTE + 1)[LANDED_STATE_BYTE]
        out.append(Rec(pos, p.end, p.msg_id, (p.sysid, p.compid), t, landed))
        pos = p.end
    if pos != len(buf):
        raise TrimError(f"{len(buf) - pos} bytes after the last whole record")
    return out


def window_records(recs: Sequence[Rec], window: Window) -> range:
    """Indices of the records in ``window`` (see the module docstring for where it is cut)."""
    start_ms, end_ms = window
    first = 0 if start_ms <= 0 else next(
        (i for i, r in enumerate(recs) if r.attitude_ms is not None and r.attitude_ms >= start_ms), None)
    if first is None:
        raise TrimError(f"no ATTITUDE at or after {start_ms} ms")
    last = next((i for i, r in enumerate(recs) if r.attitude_ms is not None and r.attitude_ms >= end_ms),
                len(recs))
    if last <= first:
        raise TrimError(f"window {window} holds no records")
    return range(first, last)


def check_landed_state(recs: Sequence[Rec], pieces: Sequence[range]) -> None:
    """Each piece after the first must give the replayed link its own landed state before its
    first sample: the link holds the last EXTENDED_SYS_STATE it saw (from the previous piece)
    and withholds samples only until the autopilot's next HEARTBEAT reconnects it. A stale
    "on the ground" in the air makes the ground-contact rule take the hover height for the
    ground, and the observers stay frozen for the rest of the replay."""
    autopilot = next(r.source for r in recs if r.attitude_ms is not None)
    held: int | None = None
    for n, piece in enumerate(pieces):
        mine = [recs[i] for i in piece]
        first_state = next((r for r in mine if r.landed_state is not None), None)
        if n > 0 and held is not None and first_state is not None and first_state.landed_state != held:
            first_hb = next((r for r in mine if r.msg_id == MSG_HEARTBEAT and r.source == autopilot), None)
            if first_hb is None or first_hb.start < first_state.start:
                raise TrimError(f"piece {n} starts landed_state {first_state.landed_state} after the "
                                f"autopilot's heartbeat, while the link still holds {held} from before it")
        states = [r.landed_state for r in mine if r.landed_state is not None]
        held = states[-1] if states else held


def trim(buf: bytes, windows: Sequence[Window]) -> tuple[bytes, int, int]:
    """The records of ``buf`` inside ``windows`` (in order, each once), how many they are, and how
    many the source has."""
    recs = records(buf)
    pieces = [window_records(recs, w) for w in windows]
    check_landed_state(recs, pieces)
    keep = sorted(set().union(*pieces))
    return b"".join(buf[recs[i].start:recs[i].end] for i in keep), len(keep), len(recs)


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def onset_ms(folder: str, entry: dict[str, Any]) -> int | None:
    """The fault onset in the source manifest's words (ArduPilot: top level; PX4: its fault)."""
    if folder == "px4-sih":
        return entry["fault"]["onset_time_boot_ms"] if entry.get("fault") else None
    return entry["onset_time_boot_ms"]


def faulty_motor(folder: str, entry: dict[str, Any]) -> int | None:
    if folder == "px4-sih":
        return entry["fault"]["motor"] if entry.get("fault") else None
    return entry["motor"]


def trim_folder(src: Path, out: Path, folder: str, cuts: Sequence[Cut]) -> dict[str, Any]:
    """Write the folder's trimmed files and return its manifest."""
    source_manifest = json.loads((src / folder / "manifest.json").read_text())
    by_case = {f["case"]: f for f in source_manifest["files"]}
    (out / folder).mkdir(parents=True, exist_ok=True)
    files = []
    for cut in cuts:
        raw = (src / folder / cut.file).read_bytes()
        kept, n, n_source = trim(raw, cut.windows_ms)
        (out / folder / cut.file).write_bytes(kept)
        entry = by_case[cut.case]
        files.append({
            "case": cut.case,
            "file": cut.file,
            "onset_time_boot_ms": onset_ms(folder, entry),
            "motor": faulty_motor(folder, entry),
            "kept": {"windows_time_boot_ms": [list(w) for w in cut.windows_ms], "why": cut.why,
                     "records": n, "size_bytes": len(kept), "sha256": sha256(kept)},
            "source": {"file": f"{folder}/{cut.file}", "records": n_source,
                       "size_bytes": len(raw), "sha256": sha256(raw)},
            "source_facts": {k: entry[k] for k in SOURCE_FACTS[folder] if k in entry},
        })
    return {
        "description": (f"Trimmed copies of the shared recordings in {folder}/ (see that folder's "
                        "README.md and manifest.json for the full flights), made by tools/trim_tlog.py: "
                        "every kept record is the source's record, byte for byte; time_boot_ms is the "
                        "source's, so onsets and landmarks are unchanged."),
        "source_description": source_manifest["description"],
        "windows": ("[start_ms, end_ms) of the autopilot's time_boot_ms, cut at ATTITUDE records; "
                    "the first window is the link's set-up, from the start of the recording"),
        "files": files,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.trim_tlog", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--src", type=Path, required=True,
                    help="the full recordings: a folder holding ardupilot-sitl/ and px4-sih/")
    ap.add_argument("--out", type=Path, default=REPO / "tests" / "data", help="default: tests/data")
    args = ap.parse_args(argv)
    try:
        for folder in dict.fromkeys(c.folder for c in PLAN):
            manifest = trim_folder(args.src, args.out, folder, [c for c in PLAN if c.folder == folder])
            (args.out / folder / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n")
            for f in manifest["files"]:
                print(f"{folder}/{f['file']}: {f['kept']['records']} of {f['source']['records']} records, "
                      f"{f['kept']['size_bytes']} of {f['source']['size_bytes']} bytes")
    except (OSError, KeyError, TrimError) as exc:
        print(f"tools.trim_tlog: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
