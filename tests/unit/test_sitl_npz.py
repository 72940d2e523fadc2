"""sitl.npz writes the very bytes zipfile writes for the same members (numpy's npz layout), and
numpy reads them back.

What is checked: byte equality with ``zipfile.ZipFile`` + ``numpy.lib.format.write_array`` for
arrays of every kind a trace holds (floats, integers, strings, 0-d, empty), for a saved trace,
and with zipfile's zip64 limits lowered so the zip64 records (central directory extras, end
records) are written too.
"""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np
import pytest

from sitl.npz import write_npz
from sitl.offline import run
from sitl.scenario import load_scenario
from sitl.trace import NPZ_DEFLATE_LEVEL, Trace

LEVEL = NPZ_DEFLATE_LEVEL


def _zipfile_npz(path: Path, arrays: dict[str, np.ndarray], level: int) -> None:
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=level) as z:
        for key, a in arrays.items():
            with z.open(f"{key}.npy", "w", force_zip64=True) as fh:
                np.lib.format.write_array(fh, np.asanyarray(a), allow_pickle=False)


def _arrays() -> dict[str, np.ndarray]:
    rng = np.random.default_rng(1)
    return {
        "time_s": np.arange(20_001) * 0.01,
        "state": np.cumsum(rng.normal(size=(20_001, 12)), axis=0),
        "flags": (rng.random((20_001, 3)) < 0.1).astype(float),
        "name": np.array("rectangle_fault_free"),
        "event_tick": np.array([1200, 90_000], dtype=np.int64),
        "event_kind": np.array(["liftoff", "touchdown"], dtype=str),
        "event_detail": np.array([], dtype=str),
        "event_time_s": np.zeros(0),
    }


@pytest.mark.parametrize("level", [LEVEL, 6])
def test_bytes_equal_zipfiles(tmp_path: Path, level: int) -> None:
    arrays = _arrays()
    _zipfile_npz(tmp_path / "a.npz", arrays, level)
    write_npz(tmp_path / "b.npz", arrays, level)
    assert (tmp_path / "a.npz").read_bytes() == (tmp_path / "b.npz").read_bytes()
    with np.load(tmp_path / "b.npz") as z:
        assert list(z.keys()) == list(arrays)
        for k, a in arrays.items():
            assert np.array_equal(z[k], a) and z[k].dtype == a.dtype


def test_zip64_records_equal_zipfiles(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """With the limits lowered, sizes and offsets above them take zipfile's zip64 records."""
    monkeypatch.setattr(zipfile, "ZIP64_LIMIT", 1000)
    monkeypatch.setattr(zipfile, "ZIP_FILECOUNT_LIMIT", 3)
    arrays = _arrays()
    _zipfile_npz(tmp_path / "a.npz", arrays, LEVEL)
    write_npz(tmp_path / "b.npz", arrays, LEVEL)
    a = (tmp_path / "a.npz").read_bytes()
    assert b"PK\x06\x06" in a  # the zip64 end record is there to compare
    assert a == (tmp_path / "b.npz").read_bytes()


def test_a_saved_trace_equals_zipfiles(tmp_path: Path) -> None:
    tr = run(load_scenario("takeoff_land").replace(duration_s=20.0))
    path = tr.save(tmp_path / "new")
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.keys()}
    _zipfile_npz(tmp_path / "ref.npz", arrays, LEVEL)
    assert path.read_bytes() == (tmp_path / "ref.npz").read_bytes()
    back = Trace.load(path)
    assert np.array_equal(back.state, tr.state) and back.events == tr.events
