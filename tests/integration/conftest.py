"""Integration-test set-up: the companion's compiled observer kernel is built once, here.

numba caches it on disk (companion/__pycache__), so the companion processes these tests start
load it in ~0.2 s instead of each compiling it (~6 s on a fresh checkout) inside their start-up
timeouts. (tests/conftest.py does the same for the SITL's kernels.)
"""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session", autouse=True)
def _compiled_observer_kernel() -> None:
    from companion.observers import compile_kernel

    compile_kernel()
