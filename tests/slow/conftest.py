"""Fixtures of the slow tests."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
#: compiling the batch kernel on a cold cache takes ~20–150 s (docs/performance.md)
WARM_UP_TIMEOUT_S = 900


@pytest.fixture(scope="session")
def batch_kernel_in_cache() -> None:
    """The batched simulator's kernel in numba's disk cache, compiled by a process of its own.

    A process that compiles the batch kernel flies it with other last bits than the cached kernel
    every later process loads (it is compiled with fast-math; docs/performance.md): a test that
    compares flights across processes (Dask workers, a golden file) must have every side load it
    from the cache, the test's own process included, so it must not compile it itself.
    (`make test` fills the cache before pytest starts whenever a kernel source changed, so the
    unit tests that fly the batch in this process load it too; the Makefile's KERNELS.)
    """
    env = dict(os.environ, PYTHONPATH=str(REPO))
    subprocess.run([sys.executable, "-c", "from sitl.batch import warm_up; warm_up()"], cwd=REPO, env=env,
                   check=True, capture_output=True, timeout=WARM_UP_TIMEOUT_S)
