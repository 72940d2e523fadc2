"""tools.trim_tlog: what a trimmed recording keeps, and that tests/data is what its manifests say.

The trimming is checked on crafted tlogs (one heartbeat a second, a frame every 10 ms): a window
keeps exactly the records from its first ATTITUDE to the next window's end, each byte for byte,
and a piece that would leave the replayed link holding the previous piece's landed state is
refused. The recorded files are checked against their manifests (size, hash, whole records), so
a re-cut that forgot the manifest, or a manifest edited by hand, fails here.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest
from link_fakes import FakeAutopilot, flight, write_tlog

from companion.mavlink.dialect import mavftc
from companion.mavlink.framer import iter_tlog
from tools.trim_tlog import PLAN, TrimError, records, trim

REPO = Path(__file__).resolve().parents[2]
DATA = REPO / "tests" / "data"
PERIOD_MS = 10


def crafted(tmp_path: Path, t1_ms: int = 3000) -> bytes:
    ap = FakeAutopilot()
    return write_tlog(tmp_path / "full.tlog", flight(ap, 0, t1_ms, period_ms=PERIOD_MS)).read_bytes()


def attitude_times(buf: bytes) -> list[int]:
    return [r.attitude_ms for r in records(buf) if r.attitude_ms is not None]


def test_a_window_keeps_the_records_between_its_attitudes_unchanged(tmp_path: Path) -> None:
    full = crafted(tmp_path)
    kept, n, n_source = trim(full, ((0, 500), (1200, 2000)))
    assert n_source == len(records(full))
    assert attitude_times(kept) == [*range(0, 500, PERIOD_MS), *range(1200, 2000, PERIOD_MS)]
    # every kept record is a record of the source, in the source's order
    src = [full[r.start:r.end] for r in records(full)]
    got = [kept[r.start:r.end] for r in records(kept)]
    assert len(got) == n
    positions = [src.index(rec) for rec in got]
    assert positions == sorted(positions)
    # heartbeats at 0, 1 and 2 s: the one at 1 s lies between the windows; the one at 2 s was
    # recorded just before ATTITUDE 2000, the end of the second window, so it is inside it
    heartbeats = [r for r in records(kept) if r.msg_id == mavftc.MAVLINK_MSG_ID_HEARTBEAT]
    assert len(heartbeats) == 2


def test_overlapping_windows_keep_each_record_once(tmp_path: Path) -> None:
    full = crafted(tmp_path)
    kept, _, _ = trim(full, ((0, 1000), (500, 1500)))
    assert attitude_times(kept) == list(range(0, 1500, PERIOD_MS))


def test_a_window_without_attitude_is_an_error(tmp_path: Path) -> None:
    with pytest.raises(TrimError, match="no ATTITUDE"):
        trim(crafted(tmp_path), ((0, 500), (5000, 6000)))


def test_a_piece_must_bring_its_landed_state_before_its_heartbeat(tmp_path: Path) -> None:
    ap = FakeAutopilot()
    ground, air = mavftc.MAV_LANDED_STATE_ON_GROUND, mavftc.MAV_LANDED_STATE_IN_AIR

    def frames(t0_ms: int, t1_ms: int) -> list[tuple[float, bytes]]:
        return [(t / 1000.0, m) for t in range(t0_ms, t1_ms, PERIOD_MS) for m in ap.frame(t)]

    setup = [(0.0, ap.heartbeat()), (0.0, ap.landed(ground)), *frames(0, 500)]
    # in the air from 1 s; the second piece brings that state after (late) or before (early) the
    # heartbeat that reconnects the replayed link
    late = [(1.0, ap.heartbeat()), (1.0, ap.landed(air))]
    early = [(1.0, ap.landed(air)), (1.0, ap.heartbeat())]
    windows = ((0, 500), (1000, 1500))
    for name, piece, ok in (("late", late, False), ("early", early, True)):
        full = write_tlog(tmp_path / f"{name}.tlog", setup + frames(1000, 1010) + piece + frames(1010, 1500))
        if ok:
            assert attitude_times(trim(full.read_bytes(), windows)[0])[-1] == 1490
        else:
            with pytest.raises(TrimError, match="landed_state"):
                trim(full.read_bytes(), windows)
    # the same state on both sides of the cut needs nothing
    same = write_tlog(tmp_path / "same.tlog", setup + frames(1000, 1010)
                      + [(1.0, ap.heartbeat()), (1.0, ap.landed(ground))] + frames(1010, 1500))
    assert trim(same.read_bytes(), windows)[1] > 0


def test_the_plan_covers_every_recorded_file() -> None:
    on_disk = {(p.parent.name, p.name) for p in DATA.glob("*/*.tlog")}
    assert on_disk == {(c.folder, c.file) for c in PLAN}


@pytest.mark.parametrize("folder", sorted({c.folder for c in PLAN}))
def test_recorded_files_are_what_their_manifest_says(folder: str) -> None:
    manifest = json.loads((DATA / folder / "manifest.json").read_text())
    assert {f["case"] for f in manifest["files"]} == {c.case for c in PLAN if c.folder == folder}
    for f in manifest["files"]:
        data = (DATA / folder / f["file"]).read_bytes()
        assert len(data) == f["kept"]["size_bytes"]
        assert hashlib.sha256(data).hexdigest() == f["kept"]["sha256"]
        recs = list(iter_tlog(data))
        assert len(recs) == f["kept"]["records"] and recs[-1].packet.end == len(data)
        cut = next(c for c in PLAN if c.folder == folder and c.case == f["case"])
        assert [tuple(w) for w in f["kept"]["windows_time_boot_ms"]] == list(cut.windows_ms)
        onset = f["onset_time_boot_ms"]
        if onset is not None:  # a fault file keeps its onset
            assert any(start <= onset < end for start, end in cut.windows_ms)
