"""The sweep's rows for given seeds are the ones main gave: ``tools.sweep``'s results.csv, byte for byte.

``data/sweep_main_results.csv`` is main's (commit db9cafd, numba 0.68.1, x86-64 with FMA and
AVX-512) output for :data:`ARGS`: normal, PFTC and AFTC, a tolerated, a failed and a crashing
magnitude of a constant and a sine thrust loss, two seeds. A change to the batch's structure
(loop order, buffers, scheduling) must leave every float of it unchanged. A change of a law, of
numba or of the machine can move the last bits; then re-record it on purpose from the commit
that is the new reference with the command in :data:`ARGS`, and say why in the commit.

Both steps run in processes of their own, the kernel compiled into numba's cache by the first:
a process that compiles the batch kernel flies it with last bits other than the cached kernel
every later process loads (docs/performance.md), and the golden is a cached kernel's.
"""

from __future__ import annotations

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


def _python(code_or_module: list[str], cwd: Path) -> None:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    subprocess.run([sys.executable, *code_or_module], cwd=cwd, env=env, check=True, capture_output=True,
                   timeout=RUN_TIMEOUT_S)


@pytest.mark.slow
def test_sweep_rows_equal_mains(tmp_path: Path) -> None:
    _python(["-c", "from sitl.batch import warm_up; warm_up()"], REPO)
    out = tmp_path / "sweep"
    _python(["-m", "tools.sweep", *ARGS, "--out", str(out)], REPO)
    got = (out / "results.csv").read_text()
    want = GOLDEN.read_text()
    assert got.count("\n") == want.count("\n") == 1 + 2 * 3 * 3 * 2
    assert {"True", "False"} <= {line.split(",")[5] for line in want.splitlines()[1:]}  # some crash
    assert got == want
