"""sitl.npz writes the very bytes zipfile writes for the same members (numpy's npz layout), and
numpy reads them back; members deflating would hardly shrink are stored.

What is checked: byte equality with ``zipfile.ZipFile`` + ``numpy.lib.format.write_array`` for
arrays of every kind a trace holds (floats, integers, strings, 0-d, empty), deflated and stored
members mixed, for a saved trace, and with zipfile's zip64 limits lowered so the zip64 records
(central directory extras, end records) are written too; which members are stored: noisy
floats, not smooth, constant or small ones, and a 300 s run's true and measured state.
"""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np
import pytest

from sitl.npz import STORE_ABOVE_RATIO, worth_deflating, write_npz
from sitl.offline import run
from sitl.scenario import load_scenario
from sitl.trace import NPZ_DEFLATE_LEVEL, Trace

LEVEL = NPZ_DEFLATE_LEVEL


def _zipfile_npz(path: Path, arrays: dict[str, np.ndarray], level: int) -> None:
    with zipfile.ZipFile(path, "w") as z:
        for key, a in arrays.items():
            info = zipfile.ZipInfo(f"{key}.npy")
            if worth_deflating(a, level):
                info.compress_type = zipfile.ZIP_DEFLATED
                info._compresslevel = level  # type: ignore[attr-defined]  # what ZipFile(compresslevel=) sets
            with z.open(info, "w", force_zip64=True) as fh:
                np.lib.format.write_array(fh, np.asanyarray(a), allow_pickle=False)


def _methods(path: Path) -> dict[str, int]:
    with zipfile.ZipFile(path) as z:
        return {i.filename.removesuffix(".npy"): i.compress_type for i in z.infolist()}


def _arrays() -> dict[str, np.ndarray]:
    rng = np.random.default_rng(1)
    return {
        "time_s": np.arange(20_001) * 0.01,
        "state": np.cumsum(rng.normal(size=(20_001, 12)), axis=0),  # noisy: stored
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
    assert set(_methods(tmp_path / "b.npz").values()) == {zipfile.ZIP_DEFLATED, zipfile.ZIP_STORED}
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


def test_noisy_members_are_stored_the_others_deflated() -> None:
    rng = np.random.default_rng(2)
    n = 30_001
    t = np.arange(n) * 0.01
    assert not worth_deflating(np.sin(t) + 1e-3 * rng.normal(size=n), LEVEL)
    assert not worth_deflating(rng.normal(size=(n, 4)), LEVEL)
    for smooth in (t, np.zeros((n, 4)), np.repeat(rng.normal(size=n // 100), 100), rng.normal(size=1000)):
        assert worth_deflating(smooth, LEVEL)
    assert 0.0 < STORE_ABOVE_RATIO < 1.0


def test_a_runs_noisy_state_is_stored(tmp_path: Path) -> None:
    """The 300 s rectangle: its true and measured state deflate by ~17 %, so they are stored;
    the time, the reference and the fault columns deflate to under a third and are deflated."""
    tr = run(load_scenario("rectangle_fault_free"))
    methods = _methods(tr.save(tmp_path))
    assert methods["state"] == methods["measured"] == zipfile.ZIP_STORED
    for key in ("time_s", "reference_pos_m", "fault_u_offset", "flags", "name"):
        assert methods[key] == zipfile.ZIP_DEFLATED, key
    back = Trace.load(tmp_path)
    assert np.array_equal(back.state, tr.state) and np.array_equal(back.measured, tr.measured)
