"""The sweep's rows for given seeds are the ones main gave: ``tools.sweep``'s results.csv.

``data/sweep_main_results.csv`` is main's (commit db9cafd, numba 0.68.1, x86-64 with FMA and
AVX-512) output for :data:`ARGS`: normal, PFTC and AFTC, a tolerated, a failed and a crashing
magnitude of a constant and a sine thrust loss, two seeds. A change to the batch's structure
(loop order, buffers, scheduling) must leave every verdict unchanged and every figure within
:data:`REL_TOL`: not byte for byte, because the batch is compiled with fast-math, so the last
bits follow the code around an inlined law and the machine's vector units (another CPU, or a
law's unrelated edit, moves them by ~1e-16 relative), which is not a change of behaviour. A real
change of a law moves them by far more; then re-record on purpose from the commit that is the
new reference with the command in :data:`ARGS`, and say why in the commit.

The sweep runs in a process of its own on the kernel the ``batch_kernel_in_cache`` fixture put
in numba's cache (conftest.py): the golden is a cached kernel's.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
GOLDEN = Path(__file__).resolve().parent / "data" / "sweep_main_results.csv"
#: python -m tools.sweep ... --out DIR gave GOLDEN
ARGS = ("--magnitudes", "0", "4", "11", "--faults", "const_loss", "sine_0.2hz", "--seeds", "2",
        "--duration-s", "20", "--fault-start-s", "5", "--no-progress")
RUN_TIMEOUT_S = 900
#: figures agree to this relative tolerance (fast-math last bits are ~1e-16; a behaviour change is ≫ 1e-9)
REL_TOL = 1e-9
#: ... or to this absolute one, for figures that are ~0 [their unit]
ABS_TOL = 1e-12


def _python(code_or_module: list[str], cwd: Path) -> None:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    subprocess.run([sys.executable, *code_or_module], cwd=cwd, env=env, check=True, capture_output=True,
                   timeout=RUN_TIMEOUT_S)


@pytest.mark.slow
@pytest.mark.usefixtures("batch_kernel_in_cache")
def test_sweep_rows_equal_mains(tmp_path: Path) -> None:
    out = tmp_path / "sweep"
    _python(["-m", "tools.sweep", *ARGS, "--out", str(out)], REPO)
    got = (out / "results.csv").read_text()
    want = GOLDEN.read_text()
    assert got.count("\n") == want.count("\n") == 1 + 2 * 3 * 3 * 2
    assert {"True", "False"} <= {line.split(",")[5] for line in want.splitlines()[1:]}  # some crash
    got_rows = [line.split(",") for line in got.splitlines()]
    want_rows = [line.split(",") for line in want.splitlines()]
    assert got_rows[0] == want_rows[0]
    for got_row, want_row in zip(got_rows[1:], want_rows[1:], strict=True):
        for name, g, w in zip(want_rows[0], got_row, want_row, strict=True):
            if _is_float(w) and "." in w or w == "nan":
                assert math.isclose(float(g), float(w), rel_tol=REL_TOL, abs_tol=ABS_TOL) or (
                    math.isnan(float(g)) and math.isnan(float(w))), (name, want_row[:4], g, w)
            else:
                assert g == w, (name, want_row[:4], g, w)


def _is_float(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True
