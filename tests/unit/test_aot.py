"""The ahead-of-time kernels (companion.model.aot_build, companion.model.jit.Kernel): built by
``mavftc-compile``, the same bits as numba's JIT, and a process whose Python calls all have the
declared types never imports numba (the point of it: ~0.6 CPU s of every start)."""

from __future__ import annotations

import importlib
import json
import math
import os
import pkgutil
import socket
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from companion.model import jit as J
from companion.model.aot_build import AOT_MODULES

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "tests" / "data"

pytestmark = pytest.mark.skipif(not J.JIT_ACTIVE, reason="ahead-of-time kernels are numba's")

#: prints whether the child imported numba, after running what the test gives it
_REPORT = "print('NUMBA_IMPORTED', 'numba' in sys.modules)"


def _python(code: str, aot: bool, timeout_s: float = 300.0) -> str:
    env = {**os.environ, J.AOT_ENV: "1" if aot else "0", "PYTHONPATH": str(ROOT)}
    done = subprocess.run([sys.executable, "-c", f"import sys\n{code}\n{_REPORT}"], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=timeout_s, check=False)
    assert done.returncode == 0, done.stderr[-3000:]
    return done.stdout


def _numba_imported(out: str) -> bool:
    line = [ln for ln in out.splitlines() if ln.startswith("NUMBA_IMPORTED")][-1]
    return line.split()[-1] == "True"


def test_the_module_is_built_for_these_sources() -> None:
    path = J.aot_path()
    assert path is not None and path.exists(), "no ahead-of-time module: run mavftc-compile"
    manifest = json.loads(path.with_name(J.AOT_MANIFEST_NAME).read_text())
    for name in AOT_MODULES:
        importlib.import_module(name)
    declared = {k.symbol for k in J.aot_kernels()}
    assert declared and declared <= set(manifest["exports"])


def test_every_kernel_with_a_signature_is_in_a_built_module() -> None:
    # a kernel declaring aot= in a module the build does not import would silently stay JIT
    for package in ("sitl", "companion"):
        for info in pkgutil.walk_packages([str(ROOT / package)], prefix=f"{package}."):
            if info.name.endswith("__main__"):
                continue
            importlib.import_module(info.name)
    modules = {k.py_func.__module__ for k in J._KERNELS if k.aot is not None}
    assert modules and modules <= set(AOT_MODULES)


@pytest.mark.parametrize(("scenario", "duration_s"), [
    ("rotor_loss_hover", 25.0),    # the rotor-loss law, touchdown, disarm
    ("scenario1_f2", 90.0),        # a fault window, the trajectory
    ("noise_actuator", 15.0),      # both noise streams
])
def test_an_offline_run_is_the_jit_bit_for_bit_without_numba(tmp_path: Path, scenario: str,
                                                             duration_s: float) -> None:
    outs = {}
    for aot in (True, False):
        out_dir = tmp_path / ("aot" if aot else "jit")
        code = ("from sitl.__main__ import main\n"
                f"main(['run', {scenario!r}, '--out', {str(out_dir)!r}, '--duration', '{duration_s}', "
                "'--no-plots'])")
        outs[aot] = _numba_imported(_python(code, aot))
        assert (out_dir / "events.csv").exists()
    assert outs == {True: False, False: True}
    a, b = np.load(tmp_path / "aot" / "trace.npz"), np.load(tmp_path / "jit" / "trace.npz")
    assert a.files == b.files
    for name in a.files:
        assert a[name].tobytes() == b[name].tobytes(), name
    assert (tmp_path / "aot" / "events.csv").read_bytes() == (tmp_path / "jit" / "events.csv").read_bytes()


@pytest.mark.parametrize(("log", "profile"), [
    ("ardupilot-sitl/m1_080.tlog", "ardupilot_quad"),
    ("px4-sih/px4_m1_off.tlog", "px4_sih_quadx"),
])
def test_a_replay_is_the_jit_bit_for_bit_without_numba(tmp_path: Path, log: str, profile: str) -> None:
    imported = {}
    for aot in (True, False):
        tag = "aot" if aot else "jit"
        events, trace = str(tmp_path / f"{tag}.events"), str(tmp_path / f"{tag}.csv")
        code = ("from companion.__main__ import main\n"
                f"try:\n    main(['--master', {str(DATA / log)!r}, '--vehicle', {profile!r}, '--dry-run', "
                f"'--events', {events!r}, '--trace', {trace!r}])\n"
                "except SystemExit as e:\n    assert not e.code, e.code")
        imported[aot] = _numba_imported(_python(code, aot))
    assert imported == {True: False, False: True}
    events = (tmp_path / "aot.events").read_bytes()
    assert b"detect" in events or b"isolat" in events  # the faulted log's events, not an empty file
    assert events == (tmp_path / "jit.events").read_bytes()
    assert (tmp_path / "aot.csv").read_bytes() == (tmp_path / "jit.csv").read_bytes()


def test_a_served_vehicle_runs_without_numba() -> None:
    # the endpoint's per-tick path (frame periods, the rotor-loss law, faults) calls kernels from
    # Python with the declared types; one that did not would import numba here
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rx:
        rx.bind(("127.0.0.1", 0))
        rx.settimeout(30.0)
        port = rx.getsockname()[1]
        code = ("from sitl.__main__ import main\n"
                f"main(['serve', '--scenario', 'rotor_loss_hover', '--out', 'udpout:127.0.0.1:{port}', "
                "'--speedup', '20', '--duration', '14', '--no-zenoh'])")
        out = _python(code, aot=True)
        assert rx.recv(65535)  # it did send
    assert not _numba_imported(out)


def test_a_call_of_other_types_takes_the_jit() -> None:
    from sitl.noise import next_sample_s
    from sitl.physics import motor_lag

    kernel = J.kernel_of(motor_lag)
    assert kernel is not None
    om = np.ones(4)
    target = np.full(4, 3.0)
    expected = om.copy()
    kernel.py_func(expected, target, 0.5)
    kernel(om, target, 0.5)
    assert om.tolist() == expected.tolist()
    # int64 rotor speeds: the module's wrapper would read their bytes as float64; the check
    # sends the call to numba, which computes in integers as Python does
    om_i, expected_i = np.ones(4, dtype=np.int64), np.ones(4, dtype=np.int64)
    target_i = np.full(4, 3, dtype=np.int64)
    kernel.py_func(expected_i, target_i, 0.5)
    kernel(om_i, target_i, 0.5)
    assert om_i.tolist() == expected_i.tolist()
    # a strided view is not C order: numba's own specialization for it
    om_s, expected_s = np.ones(8)[::2], np.ones(8)[::2]
    kernel.py_func(expected_s, target, 0.5)
    kernel(om_s, target, 0.5)
    assert om_s.tolist() == expected_s.tolist()
    sample = J.kernel_of(next_sample_s)
    assert sample is not None and sample(0.25, 0.1) == sample.py_func(0.25, 0.1)


def test_a_module_of_other_sources_is_not_loaded(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = J.aot_path()
    assert path is not None
    fake = tmp_path / path.name
    fake.write_bytes(path.read_bytes())
    (tmp_path / J.AOT_MANIFEST_NAME).write_text(json.dumps({"sources_hash": "0" * 16, "exports": {}}))
    monkeypatch.setattr(J, "aot_path", lambda: fake)
    monkeypatch.setattr(J, "_aot_looked", False)
    monkeypatch.setattr(J, "_aot", None)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert J._load_aot() is None
    assert any("other kernel sources" in str(w.message) for w in caught)


def test_the_guard_accepts_exactly_the_declared_kinds() -> None:
    check = J._make_check([["a", "d", 2, "C"], ["i"], ["f"], ["b"], ["t", 3, "f"]])
    good = (np.zeros((2, 2)), 3, 1.5, True, (0.0, 1, np.float64(2.0)))
    assert check(*good)
    for i, bad in enumerate([np.zeros(2), 3.0, "x", 1, (0.0, 1.0)]):
        args = list(good)
        args[i] = bad
        assert not check(*args), (i, bad)
    assert not check(np.zeros((2, 2), dtype=np.float32), 3, 1.5, True, (0.0, 1.0, 2.0))
    assert not check(np.zeros((4, 4))[:, ::2], 3, 1.5, True, (0.0, 1.0, 2.0))
    assert check(np.zeros((2, 2)), np.int64(3), math.inf, np.bool_(False), (0.0, 1.0, 2.0))
