"""numba for every compiled kernel of the project, with a plain-Python fallback: one compile policy.

Owns: :func:`jit` (the one set of compile options every kernel uses), :data:`HAVE_NUMBA`,
:data:`JIT_ACTIVE`, :data:`prange`, where compiled kernels are cached (:data:`CACHE_DIR`) and
:func:`prune_stale_caches`. Must not touch: any maths (the kernels live with the maths they
compute) and nothing at import beyond reading the kernel sources' bytes for the cache key.

Why compiled kernels at all: one vehicle's physics tick in plain Python floats costs ~6 µs for
RK4 (four stage evaluations of eq. 1, ~150 float operations, each ~20 ns in the interpreter);
the same code compiled costs ~0.1 µs plus ~0.5 µs to call it. Without numba (or with
``NUMBA_DISABLE_JIT=1``) every kernel runs as the plain Python it is written in: same results,
slower.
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
#: the same code interpreted (tests state their tolerances). ``jit(exact=True)`` leaves it off,
#: for kernels that must equal their plain-Python reference to the bit.
FASTMATH = frozenset({"nsz", "arcp", "contract", "afn", "reassoc"})

#: The root both packages are installed under (the checkout, or site-packages).
SOURCE_ROOT = Path(__file__).resolve().parents[2]

#: Every file with compiled kernels or code compiled into them, relative to :data:`SOURCE_ROOT`.
#: Kernels call into each other across modules, and numba's cache notices a change only in the
#: file of the function it cached, not in the functions it compiled in from other files (numba
#: issue #1833): an edit of faults.py would leave the batch's cached kernel running the old fault
#: code. The cache therefore lives in a directory named by a hash of all of these files, so any
#: edit of any of them is a fresh cache. A file missing here (the companion installed without
#: ``sitl``) is left out of the hash. A new module with kernels belongs in this list.
KERNEL_SOURCES = (
    "companion/model/jit.py", "companion/model/mixer.py", "companion/model/thau.py",
    "companion/observers.py", "sitl/physics.py", "sitl/faults.py", "sitl/control.py",
    "sitl/trajectory.py", "sitl/noise.py", "sitl/sim.py", "sitl/sim_kernel.py", "sitl/batch.py",
    "sitl/rotor_loss.py", "sitl/frame_kernel.py",
)
#: a cache directory's name: this prefix and the first hex digits of the sources' hash
CACHE_PREFIX = "numba-"
CACHE_HASH_HEX_DIGITS = 16


def _sources_hash() -> str:
    h = hashlib.sha256()
    for name in KERNEL_SOURCES:
        path = SOURCE_ROOT / name
        if path.exists():
            h.update(name.encode())
            h.update(path.read_bytes())
    return h.hexdigest()[:CACHE_HASH_HEX_DIGITS]


def _cache_base() -> Path:
    """``companion/model/__pycache__`` where writable, else the user's cache directory (an
    installed, read-only package). Only looked at, never created, here."""
    base = Path(__file__).resolve().parent / "__pycache__"
    probe = base if base.exists() else base.parent
    if os.access(probe, os.W_OK):
        return base
    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "mavftc"


#: where the compiled kernels are cached (see KERNEL_SOURCES); None without numba
CACHE_DIR: Path | None = _cache_base() / f"{CACHE_PREFIX}{_sources_hash()}" if HAVE_NUMBA else None


def prune_stale_caches() -> list[Path]:
    """Remove the caches of earlier versions of the kernel sources (best effort); returns them.
    Called by the explicit compile steps (``sitl.sim.compile_kernels``,
    ``companion.observers.compile_kernel``), never at import."""
    if CACHE_DIR is None or not CACHE_DIR.parent.exists():
        return []
    stale = [d for d in CACHE_DIR.parent.glob(f"{CACHE_PREFIX}*") if d != CACHE_DIR]
    for d in stale:
        shutil.rmtree(d, ignore_errors=True)
    return stale


def jit(parallel: bool = False, inline: bool = False, exact: bool = False,
        signature: Any = None) -> Callable[[Any], Any]:
    """``numba.njit`` with the project's options, cached in :data:`CACHE_DIR`, or the function
    unchanged without numba or with ``NUMBA_DISABLE_JIT=1``.

    ``exact``: no fast-math (the result equals the plain-Python reference to the bit);
    ``signature``: compile eagerly for these types instead of at the first call."""

    def deco(fn: Any) -> Any:
        if not JIT_ACTIVE:  # no numba, or NUMBA_DISABLE_JIT (numba.njit would return fn itself)
            return fn
        opts: dict[str, Any] = {"cache": False, "parallel": parallel, "error_model": "numpy",
                                "nogil": True, "inline": "always" if inline else "never"}
        if not exact:
            opts["fastmath"] = set(FASTMATH)
        disp = numba.njit(**opts)(fn)
        # numba picks a function's cache location when caching is enabled, from config.CACHE_DIR:
        # set it for this call only, so other numba users in the process keep their own.
        cfg: Any = numba.config
        old = cfg.CACHE_DIR
        cfg.CACHE_DIR = str(CACHE_DIR)
        try:
            disp.enable_caching()
        finally:
            cfg.CACHE_DIR = old
        if signature is not None:
            disp.compile(signature)
        return disp

    return deco


def _prange(n: int) -> Any:
    return range(n)


prange: Any = numba.prange if HAVE_NUMBA else _prange

__all__ = [
    "CACHE_DIR", "FASTMATH", "HAVE_NUMBA", "JIT_ACTIVE", "KERNEL_SOURCES", "SOURCE_ROOT", "jit",
    "prange", "prune_stale_caches",
]
