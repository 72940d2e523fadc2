"""numba for every compiled kernel of the project, with a plain-Python fallback: one compile policy.

Owns: :func:`jit` (the one set of compile options every kernel uses), :data:`HAVE_NUMBA`,
:data:`JIT_ACTIVE`, ``prange``, where compiled kernels are cached (:data:`CACHE_DIR`),
:func:`prune_stale_caches`, and how a kernel called from Python picks its code: the
ahead-of-time module (:class:`Kernel`, :func:`fast_callable`; built by
``companion.model.aot_build``) or numba's JIT. Must not touch: any maths (the kernels live with
the maths they compute) and nothing at import beyond reading the kernel sources' bytes for the
cache key (numba itself is imported only when a kernel first needs it).

Why compiled kernels at all: one vehicle's physics tick in plain Python floats costs ~6 µs for
RK4 (four stage evaluations of eq. 1, ~150 float operations, each ~20 ns in the interpreter);
the same code compiled costs ~0.1 µs plus ~0.5 µs to call it. Without numba (or with
``NUMBA_DISABLE_JIT=1``) every kernel runs as the plain Python it is written in: same results,
slower.

Why ahead of time as well: importing numba and readying its registries costs ~0.6 CPU s of every
process's start (docs/performance.md), more than a whole offline run or replay. A kernel that
declares the signature it is called with from Python (``jit(aot=...)``) is also compiled into one
extension module at install, with the same machine code as the JIT's (same options, this CPU's
features); a process whose Python calls all have the declared types runs that module and never
imports numba. Anything else (other types, compiled callers, ``MAVFTC_AOT=0``, a module missing or
built for other sources) goes to numba's JIT, which gives the same bits.
"""

from __future__ import annotations

import hashlib
import importlib.machinery
import importlib.util
import json
import os
import re
import shutil
import sys
import threading
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

#: numba is installed (found, not imported: importing it costs ~0.3 s, and a process whose
#: kernels all come from the ahead-of-time module never pays it)
HAVE_NUMBA = importlib.util.find_spec("numba") is not None

#: the kernels are compiled (numba present and not disabled by ``NUMBA_DISABLE_JIT``, read as numba
#: reads it: an integer, 0 when unset)
JIT_ACTIVE = HAVE_NUMBA and not int(os.environ.get("NUMBA_DISABLE_JIT", "0") or 0)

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
    "sitl/rotor_loss.py", "sitl/frame_kernel.py", "companion/link/steady.py", "sitl/serve_kernel.py",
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


#: the kernel sources' hash: names the cache directory, and the ahead-of-time module is built for it
SOURCES_HASH = _sources_hash()
#: where the compiled kernels are cached (see KERNEL_SOURCES); None without numba
CACHE_DIR: Path | None = _cache_base() / f"{CACHE_PREFIX}{SOURCES_HASH}" if HAVE_NUMBA else None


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


#: ``MAVFTC_AOT=0`` in the environment: every kernel through numba's JIT, the ahead-of-time module
#: ignored (the tests compare both paths; a user chasing a difference can too)
AOT_ENV = "MAVFTC_AOT"
#: the ahead-of-time module's name (its ``PyInit_`` symbol) and its files in :data:`CACHE_DIR`
AOT_MODULE_NAME = "mavftc_aot"
AOT_MANIFEST_NAME = f"{AOT_MODULE_NAME}.json"


def aot_path() -> Path | None:
    """Where ``mavftc-compile`` writes the ahead-of-time module for these kernel sources."""
    if CACHE_DIR is None:
        return None
    suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
    return CACHE_DIR / f"{AOT_MODULE_NAME}{suffix}"


class AotError(RuntimeError):
    """The ahead-of-time module is there but unusable (built for other sources, damaged)."""


def aot_manifest(path: Path) -> dict[str, Any]:
    """The manifest beside the ahead-of-time module ``path`` (its exports' argument kinds),
    checked to be of these kernel sources; AotError when it is missing, damaged or of others."""
    manifest_path = path.with_name(AOT_MANIFEST_NAME)
    try:
        manifest: dict[str, Any] = json.loads(manifest_path.read_text())
    except (OSError, ValueError) as exc:
        raise AotError(f"{manifest_path}: {exc}") from exc
    if manifest.get("sources_hash") != SOURCES_HASH:
        raise AotError(f"{manifest_path} was built for other kernel sources")
    return manifest


#: every kernel made by :func:`jit`, in definition order (their numba dispatchers are made together)
_KERNELS: list[Kernel] = []
_LOCK = threading.RLock()
#: each dispatcher's kernel (a module global holds the dispatcher once numba is live)
_KERNEL_OF_DISPATCHER: dict[int, Kernel] = {}
#: numba imported and every kernel's dispatcher made; :func:`jit` returns dispatchers from then on
_numba_live = False
#: dispatchers cache their machine code in :data:`CACHE_DIR` (off in the ahead-of-time build,
#: which needs numba's IR, not cached object code)
cache_dispatchers = True
#: the loaded ahead-of-time module and its manifest, once looked for (None: not there or off)
_aot: tuple[Any, dict[str, Any]] | None = None
_aot_looked = False


def _symbol(fn: Any) -> str:
    """A kernel's name in the ahead-of-time module: its module and name as one C identifier."""
    return re.sub(r"\W", "_", f"{fn.__module__}__{fn.__qualname__}")


def _load_aot() -> tuple[Any, dict[str, Any]] | None:
    global _aot, _aot_looked
    with _LOCK:
        if _aot_looked:
            return _aot
        _aot_looked = True
        path = aot_path()
        if not JIT_ACTIVE or os.environ.get(AOT_ENV, "1") == "0" or path is None or not path.exists():
            return None
        try:
            manifest = aot_manifest(path)
            spec = importlib.util.spec_from_file_location(AOT_MODULE_NAME, path)
            if spec is None or spec.loader is None:
                raise AotError(f"{path} is not an extension module")
            module = importlib.util.module_from_spec(spec)
            spec.loader.exec_module(module)
        except (OSError, ValueError, ImportError, AotError) as exc:
            # numba's JIT computes the same bits; only the start-up is slower. Say so once.
            warnings.warn(f"ahead-of-time kernels not used ({exc}); run mavftc-compile", RuntimeWarning,
                          stacklevel=3)
            return None
        _aot = (module, manifest["exports"])
        return _aot


# What an argument of an exported kernel's signature accepts from Python (the manifest's kinds,
# written by companion.model.aot_build). numba's compiled wrapper converts without checking an
# array's dtype beyond its item size, nor its order, so a guarded call checks first and otherwise
# takes the JIT. The check is generated per export as one expression (~0.1 µs per argument).
_SCALAR_CHECKS = {
    "f": "(type({v}) is float or isinstance({v}, _REAL))",
    "i": "(type({v}) is int or isinstance({v}, _INTEGER))",
    "b": "(type({v}) is bool or isinstance({v}, _BOOL))",
}


def _check_source(spec: list[Any], v: str) -> str:
    kind = spec[0]
    if kind == "a":
        _, char, ndim, layout = spec
        order = f" and {v}.flags.c_contiguous" if layout == "C" else ""
        return f"(type({v}) is _ndarray and {v}.dtype.char == {char!r} and {v}.ndim == {ndim}{order})"
    if kind == "t":
        _, count, inner = spec
        each = _SCALAR_CHECKS[inner].format(v="x")
        return f"(type({v}) is tuple and len({v}) == {count} and all({each} for x in {v}))"
    return _SCALAR_CHECKS[kind].format(v=v)


def _make_check(specs: list[list[Any]]) -> Callable[..., bool]:
    """A function of the export's arguments: True when they have the declared types."""
    import numpy as np

    names = [f"a{i}" for i in range(len(specs))]
    body = " and ".join(_check_source(s, v) for s, v in zip(specs, names, strict=True)) or "True"
    namespace: dict[str, Any] = {"_ndarray": np.ndarray, "_REAL": (int, np.floating, np.integer),
                                 "_INTEGER": np.integer, "_BOOL": np.bool_}
    exec(f"def check({', '.join(names)}):\n    return {body}\n", namespace)  # noqa: S102 - built from the manifest's kinds
    return namespace["check"]  # type: ignore[no-any-return]


class Kernel:
    """A compiled kernel before numba is needed: its Python function, its compile options, and
    its ahead-of-time twin where ``mavftc-compile`` built one.

    Called from Python it runs the ahead-of-time code (no numba import) when the arguments have
    the declared types, else numba's dispatcher. Compiled code calling it sees the dispatcher:
    the first time numba is needed, every kernel's dispatcher is made and every module global
    holding a :class:`Kernel` is replaced by it, so numba compiles callers exactly as it would
    without this class (inlining included). ``py_func`` is the Python function; any other
    attribute is the dispatcher's."""

    def __init__(self, fn: Any, options: dict[str, Any], signature: Any, aot: str | None) -> None:
        self.py_func = fn
        self.options = options
        self.signature = signature
        self.aot = aot
        self.symbol = _symbol(fn)
        self._dispatcher: Any = None
        self._call: Callable[..., Any] | None = None
        for attr in ("__module__", "__name__", "__qualname__", "__doc__"):
            setattr(self, attr, getattr(fn, attr))

    def __call__(self, *args: Any) -> Any:
        call = self._call
        if call is None:
            call = self._call = self._python_call()
        return call(*args)

    def __getattr__(self, name: str) -> Any:  # only for what this class does not have itself
        if name.startswith("__") or name in ("_dispatcher", "_call"):
            raise AttributeError(name)
        return getattr(self.dispatcher, name)

    def __repr__(self) -> str:
        return f"<Kernel {self.__module__}.{self.__qualname__}>"

    @property
    def _numba_type_(self) -> Any:  # numba's typeof of a global it meets in compiled code
        return self.dispatcher._numba_type_

    @property
    def dispatcher(self) -> Any:
        """numba's dispatcher for this kernel (numba imported, every kernel's dispatcher made)."""
        if self._dispatcher is None:
            _make_numba_live()
        return self._dispatcher

    @property
    def native(self) -> Callable[..., Any]:
        """The ahead-of-time function without the argument check, or the dispatcher: for a hot
        call site whose arguments always have the declared types (arrays: dtype, dimensions,
        C order)."""
        loaded = _load_aot() if self.aot is not None else None
        if loaded is not None and self.symbol in loaded[1]:
            return getattr(loaded[0], self.symbol)  # type: ignore[no-any-return]
        dispatcher = self.dispatcher
        if self.aot is not None:  # the declared types, compiled now rather than in a hot loop
            dispatcher.compile(self.aot)
        return dispatcher  # type: ignore[no-any-return]

    def _python_call(self) -> Callable[..., Any]:
        loaded = _load_aot() if self.aot is not None else None
        if loaded is None or self.symbol not in loaded[1]:
            return self.dispatcher  # type: ignore[no-any-return]
        native, specs = getattr(loaded[0], self.symbol), loaded[1][self.symbol]
        check, n_args = _make_check(specs), len(specs)

        def guarded(*args: Any) -> Any:
            if len(args) == n_args and check(*args):
                return native(*args)
            return self.dispatcher(*args)

        return guarded

    def _make_dispatcher(self) -> Any:
        import numba

        disp = numba.njit(**self.options)(self.py_func)
        _KERNEL_OF_DISPATCHER[id(disp)] = self
        if cache_dispatchers:
            # numba picks a function's cache location when caching is enabled, from
            # config.CACHE_DIR: set it for this call only, so other numba users keep their own.
            cfg: Any = numba.config
            old = cfg.CACHE_DIR
            cfg.CACHE_DIR = str(CACHE_DIR)
            try:
                disp.enable_caching()
            finally:
                cfg.CACHE_DIR = old
        if self.signature is not None:
            disp.compile(self.signature)
        return disp


def _make_numba_live() -> None:
    """Import numba, make every kernel's dispatcher, and put the dispatchers where the kernels
    were in every module's globals (numba looks a compiled function's callees up there)."""
    global _numba_live
    with _LOCK:
        if _numba_live:
            return
        for kernel in _KERNELS:
            kernel._dispatcher = kernel._make_dispatcher()
        _numba_live = True
        for module in list(sys.modules.values()):
            names = getattr(module, "__dict__", None)
            if not isinstance(names, dict):
                continue
            for name, value in list(names.items()):
                if type(value) is Kernel:
                    names[name] = value._dispatcher


def kernel_of(obj: Any) -> Kernel | None:
    """The :class:`Kernel` behind ``obj`` (itself, or the dispatcher it made), else None."""
    return obj if isinstance(obj, Kernel) else _KERNEL_OF_DISPATCHER.get(id(obj))


def fast_callable(kernel: Any) -> Callable[..., Any]:
    """What a hot call site binds once: the kernel's :attr:`Kernel.native` (no argument check:
    the caller passes exactly the declared types), or the plain function without numba."""
    made_by = kernel_of(kernel)
    return made_by.native if made_by is not None else kernel


def aot_kernels() -> list[Kernel]:
    """The kernels that declared an ahead-of-time signature, among those imported so far."""
    return [k for k in _KERNELS if k.aot is not None]


def jit(parallel: bool = False, inline: bool = False, exact: bool = False,
        signature: Any = None, aot: str | None = None, refcounts: bool = True) -> Callable[[Any], Any]:
    """``numba.njit`` with the project's options, cached in :data:`CACHE_DIR`, or the function
    unchanged without numba or with ``NUMBA_DISABLE_JIT=1``.

    ``exact``: no fast-math (the result equals the plain-Python reference to the bit);
    ``signature``: compile eagerly for these types instead of at the first call;
    ``refcounts=False``: no reference counting of arrays in the kernel itself (it must not
    allocate). Why: every inlined law taking an array increfs and decrefs it at each call, an
    atomic operation on a counter the threads of a parallel loop share;
    ``aot``: the numba signature (a string: ``"void(f8[::1], i8, b1)"``) the kernel is called
    with from Python; ``mavftc-compile`` builds it ahead of time for those types
    (``companion.model.aot_build``), and a process whose Python calls all have them never
    imports numba. A kernel only compiled code calls needs none.

    numba is imported when a kernel first needs it, not here: until then this returns a
    :class:`Kernel`; after, the dispatcher itself."""

    def deco(fn: Any) -> Any:
        if not JIT_ACTIVE:  # no numba, or NUMBA_DISABLE_JIT (numba.njit would return fn itself)
            return fn
        opts: dict[str, Any] = {"cache": False, "parallel": parallel, "error_model": "numpy",
                                "nogil": True, "inline": "always" if inline else "never"}
        if not exact:
            opts["fastmath"] = set(FASTMATH)
        if not refcounts:
            opts["_nrt"] = False
        kernel = Kernel(fn, opts, signature, aot)
        with _LOCK:
            _KERNELS.append(kernel)
            if _numba_live:
                kernel._dispatcher = kernel._make_dispatcher()
                return kernel._dispatcher
        return kernel

    return deco


def _prange(n: int) -> Any:
    return range(n)


def __getattr__(name: str) -> Any:
    # ``prange`` is numba's own object (numba recognises it by identity in a parallel loop), so
    # importing it imports numba: only the batched simulator does.
    if name == "prange":
        if not HAVE_NUMBA:
            return _prange
        import numba

        return numba.prange
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "AOT_ENV", "AotError", "CACHE_DIR", "FASTMATH", "HAVE_NUMBA", "JIT_ACTIVE", "KERNEL_SOURCES", "Kernel",
    "SOURCES_HASH", "SOURCE_ROOT", "aot_kernels", "aot_manifest", "aot_path", "fast_callable", "jit",
    "kernel_of", "prune_stale_caches",
]
