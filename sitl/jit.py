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

from collections.abc import Callable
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


def jit(parallel: bool = False, inline: bool = False) -> Callable[[Any], Any]:
    """``numba.njit`` with the project's options (cached on disk), or the function unchanged."""

    def deco(fn: Any) -> Any:
        if not HAVE_NUMBA:
            return fn
        return numba.njit(cache=True, fastmath=set(FASTMATH), parallel=parallel, error_model="numpy",
                          inline="always" if inline else "never")(fn)

    return deco


def _prange(n: int) -> Any:
    return range(n)


prange: Any = numba.prange if HAVE_NUMBA else _prange

__all__ = ["FASTMATH", "HAVE_NUMBA", "JIT_ACTIVE", "jit", "prange"]
