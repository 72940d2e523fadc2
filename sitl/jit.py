"""numba for the SITL's compiled kernels, with a plain-Python fallback.

Owns: :func:`jit` (the one set of compile options every kernel uses), :data:`HAVE_NUMBA`,
:data:`JIT_ACTIVE`, :data:`prange`. Must not touch: any maths (the kernels live with the maths
they compute: :mod:`sitl.physics` for eq. 1, :mod:`sitl.batch` for the batched flight).

Why compiled kernels at all: one vehicle's physics tick in plain Python floats costs ~6 µs for
RK4 (four stage evaluations of eq. 1, ~150 float operations, each ~20 ns in the interpreter);
the same code compiled costs ~0.1 µs plus ~0.5 µs to call it, and the SITL budget for a whole
1 kHz tick (physics + control) is 15 µs. Without numba (or with ``NUMBA_DISABLE_JIT=1``) every
kernel runs as the plain Python it is written in: same results, slower.
"""

from __future__ import annotations

import hashlib
import os
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

try:  # numba is optional: every kernel also runs as plain Python
    import numba

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - exercised only where numba is absent
    numba = None  # type: ignore[assignment]
    HAVE_NUMBA = False

#: the kernels are compiled (numba present and not disabled by NUMBA_DISABLE_JIT)
JIT_ACTIVE = HAVE_NUMBA and not bool(getattr(getattr(numba, "config", None), "DISABLE_JIT", 0))

#: LLVM fast-math without 'nnan'/'ninf' (NaN marks "never" in the batch state and must survive):
#: contraction to FMA, reassociation, reciprocals. ~1.5x faster; results move by ~1e-13 against
#: the same code interpreted (tests/unit/test_batch.py and test_sitl_physics.py state tolerances).
FASTMATH = frozenset({"nsz", "arcp", "contract", "afn", "reassoc"})


#: Every module with compiled kernels, which call into each other (batch → physics, faults;
#: sim → physics, faults). numba's cache notices a change only in the file of the function it
#: cached, not in the functions it compiled in from other files (numba issue #1833), so an
#: edit of faults.py would leave batch's and sim's cached kernels running the old fault code.
#: The cache therefore lives in a directory named by a hash of all of these files: any edit of
#: any of them is a fresh cache. A new module with kernels belongs in this list.
KERNEL_SOURCES = ("jit.py", "physics.py", "faults.py", "sim.py", "batch.py")


def _cache_dir() -> Path:
    here = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for name in KERNEL_SOURCES:
        h.update((here / name).read_bytes())
    base = here / "__pycache__"
    try:
        base.mkdir(exist_ok=True)
        writable = os.access(base, os.W_OK)
    except OSError:
        writable = False
    if not writable:  # an installed, read-only package: the user's cache directory
        base = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "mavftc"
    d = base / f"numba-{h.hexdigest()[:16]}"
    if not d.exists():
        # caches of earlier versions of the sources are dead: remove them (best effort)
        for old in base.glob("numba-*"):
            shutil.rmtree(old, ignore_errors=True)
    return d


#: where the SITL's kernels are cached (see KERNEL_SOURCES); None without numba
CACHE_DIR: Path | None = _cache_dir() if HAVE_NUMBA else None


def jit(parallel: bool = False, inline: bool = False) -> Callable[[Any], Any]:
    """``numba.njit`` with the project's options, cached in :data:`CACHE_DIR`, or the function
    unchanged without numba or with ``NUMBA_DISABLE_JIT=1``."""

    def deco(fn: Any) -> Any:
        if not JIT_ACTIVE:  # no numba, or NUMBA_DISABLE_JIT (numba.njit would return fn itself)
            return fn
        disp = numba.njit(cache=False, fastmath=set(FASTMATH), parallel=parallel, error_model="numpy",
                          inline="always" if inline else "never")(fn)
        # numba picks a function's cache location when caching is enabled, from config.CACHE_DIR:
        # set it for this call only, so other numba users in the process keep their own.
        cfg: Any = numba.config
        old = cfg.CACHE_DIR
        cfg.CACHE_DIR = str(CACHE_DIR)
        try:
            disp.enable_caching()
        finally:
            cfg.CACHE_DIR = old
        return disp

    return deco


def _prange(n: int) -> Any:
    return range(n)


prange: Any = numba.prange if HAVE_NUMBA else _prange

__all__ = ["CACHE_DIR", "FASTMATH", "HAVE_NUMBA", "JIT_ACTIVE", "KERNEL_SOURCES", "jit", "prange"]
