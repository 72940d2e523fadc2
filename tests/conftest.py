"""Session set-up shared by every test.

The compiled kernels — the SITL's plant step (sitl.physics) and the companion's observer
kernel (companion.observers), both numba — are compiled once here, in the pytest process,
before any test runs. numba caches them on disk (sitl/__pycache__, companion/__pycache__), so
the SITL and companion processes that integration and slow tests start load them in ~0.2 s
instead of each compiling them (~4 s and ~6 s on a fresh checkout, longer on a loaded machine)
inside their start-up timeouts.
"""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session", autouse=True)
def _compiled_kernels() -> None:
    from companion.observers import compile_kernel
    from sitl.sim import compile_kernels

    compile_kernels()
    compile_kernel()
