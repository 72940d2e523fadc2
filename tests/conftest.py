"""Session set-up shared by every test.

The SITL's compiled plant step (sitl.physics, numba) is compiled once here, in the pytest
process, before any test runs: numba caches it on disk (sitl/__pycache__), so the SITL processes
that integration tests start load it in ~0.1 s instead of each compiling it (~4 s on a fresh
checkout, longer on a loaded machine), which would eat into their start-up timeouts.
"""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session", autouse=True)
def _compiled_sitl_kernels() -> None:
    from sitl.sim import compile_kernels

    compile_kernels()
