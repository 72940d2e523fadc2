"""The ahead-of-time kernel module: every kernel that declares ``jit(aot=SIGNATURE)`` compiled by
numba's ``pycc`` into one extension module, so that a process calling them from Python never
imports numba (~0.6 CPU s of every start: the import, its registries, scipy for its BLAS check).

Owns: which modules hold such kernels (:data:`AOT_MODULES`), building the module in
:data:`companion.model.jit.CACHE_DIR` (``python -m companion.model.aot_build``, run by
``mavftc-compile`` in a process of its own) and its manifest (each export's argument kinds, which
:class:`companion.model.jit.Kernel` checks before a call). Must not touch: the kernels, or how a
call picks its path (``companion.model.jit``).

The module is compiled for this machine's CPU and its features, as numba's JIT is, and every
export is a forwarder compiled with pycc's flags that calls the kernel's own dispatcher, made with
the kernel's options (fast-math or exact, numpy's error model): the machine code of each kernel
is what numba's JIT makes of it, so both paths give the same bits (tests/unit/test_aot.py). It is
compiled from numba's IR, not from numba's cache (pycc links IR), so it costs a compile of its
own: ~40 s here, once per change of the kernel sources. A build needs a C compiler (pycc compiles
numba's small C runtime beside it); without one, ``mavftc-compile`` says so and the kernels run
through numba's JIT.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import shutil
import sys
import tempfile
import time
from collections.abc import Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from companion.model import jit as J

#: every module with a kernel that declares an ahead-of-time signature (imported by the build);
#: a kernel in a module missing here runs through numba's JIT, correct but with numba's start-up.
#: tests/unit/test_aot.py checks no kernel of these packages is left out.
AOT_MODULES = (
    "companion.model.mixer", "companion.model.thau", "sitl.control", "sitl.faults", "sitl.noise",
    "sitl.physics", "sitl.rotor_loss", "sitl.sim_kernel", "sitl.trajectory", "sitl.frame_kernel",
    "companion.link.steady", "sitl.serve_kernel",
)


class AotBuildError(RuntimeError):
    """The ahead-of-time module could not be built (no numba, no C compiler, a signature numba
    does not accept)."""


def _arg_spec(t: Any) -> list[Any]:
    """One argument's kind in the manifest (what companion.model.jit._accepts checks)."""
    import numpy as np
    from numba import types

    if isinstance(t, types.Array):
        return ["a", np.dtype(str(t.dtype)).char, t.ndim, t.layout]
    if isinstance(t, types.UniTuple):
        return ["t", t.count, _arg_spec(t.dtype)[0]]
    if isinstance(t, types.Boolean):
        return ["b"]
    if isinstance(t, types.Integer):
        return ["i"]
    if isinstance(t, types.Float):
        return ["f"]
    raise AotBuildError(f"argument type {t} has no ahead-of-time check")


def _forwarder(dispatcher: Any, n_args: int) -> Any:
    """A function of ``n_args`` arguments that calls ``dispatcher``: what pycc compiles with its
    own flags, while the kernel itself is compiled by its dispatcher with the kernel's."""
    names = ", ".join(f"a{i}" for i in range(n_args))
    namespace: dict[str, Any] = {"_kernel": dispatcher}
    exec(f"def forward({names}):\n    return _kernel({names})\n", namespace)  # noqa: S102 - fixed text
    return namespace["forward"]


@contextmanager
def _host_features() -> Any:
    """pycc's code generator with this CPU's features, as numba's JIT uses (pycc's default is the
    CPU model's nominal features, which a virtual machine may not have all of)."""
    from numba.core import codegen

    saved = codegen.AOTCPUCodegen._customize_tm_features
    codegen.AOTCPUCodegen._customize_tm_features = codegen.JITCPUCodegen._customize_tm_features  # type: ignore[method-assign,assignment]
    try:
        yield
    finally:
        codegen.AOTCPUCodegen._customize_tm_features = saved  # type: ignore[method-assign]


def build() -> Path:
    """Build the module for the kernel sources as they are; returns its path."""
    if not J.JIT_ACTIVE:
        raise AotBuildError("numba is not installed (or NUMBA_DISABLE_JIT is set)")
    if shutil.which(os.environ.get("CC", "cc")) is None and shutil.which("gcc") is None:
        raise AotBuildError("no C compiler (cc or gcc) to link the module with")
    target = J.aot_path()
    assert target is not None
    J.cache_dispatchers = False  # pycc links numba's IR, which a cached kernel does not keep
    for name in AOT_MODULES:
        importlib.import_module(name)
    kernels = J.aot_kernels()
    from numba import njit
    from numba.core import sigutils
    from numba.pycc import CC

    exports: dict[str, list[list[Any]]] = {}
    cc = CC(J.AOT_MODULE_NAME)
    cc.target_cpu = "host"
    with tempfile.TemporaryDirectory(prefix="mavftc-aot-") as tmp:
        cc.output_dir = tmp
        for kernel in kernels:
            args, _ = sigutils.normalize_signature(kernel.aot)
            # a kernel inlined into its callers is called here as a function of its own, as a
            # Python call of its dispatcher would run it
            options = {**kernel.options, "inline": "never"}
            dispatcher = kernel.dispatcher if options == kernel.options else njit(**options)(kernel.py_func)
            cc.export(kernel.symbol, kernel.aot)(_forwarder(dispatcher, len(args)))
            exports[kernel.symbol] = [_arg_spec(t) for t in args]
        with _host_features():
            try:
                cc.compile()
            except Exception as exc:  # distutils' and LLVM's errors have no common type
                raise AotBuildError(f"pycc failed: {exc}") from exc
        built = Path(tmp) / target.name
        target.parent.mkdir(parents=True, exist_ok=True)
        manifest = {"sources_hash": J.SOURCES_HASH, "exports": exports}
        # the manifest goes last: a module without it is not loaded, so a build interrupted
        # half-way leaves the JIT in charge rather than a module of other sources
        manifest_path = target.with_name(J.AOT_MANIFEST_NAME)
        manifest_path.unlink(missing_ok=True)
        os.replace(built, target)
        tmp_manifest = manifest_path.with_suffix(".tmp")
        tmp_manifest.write_text(json.dumps(manifest, indent=1, sort_keys=True))
        os.replace(tmp_manifest, manifest_path)
    return target


def up_to_date() -> bool:
    """The module for these kernel sources is there, with every declared kernel in it."""
    path = J.aot_path()
    if path is None or not path.exists():
        return False
    try:
        exports = J.aot_manifest(path)["exports"]
    except (J.AotError, KeyError):
        return False
    for name in AOT_MODULES:
        importlib.import_module(name)
    return {k.symbol for k in J.aot_kernels()} <= set(exports)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m companion.model.aot_build",
                                 description=__doc__.split("\n")[0])
    ap.add_argument("--force", action="store_true", help="build even if the module is up to date")
    args = ap.parse_args(argv)
    t0 = time.monotonic()
    if not args.force and J.JIT_ACTIVE and up_to_date():
        print(f"aot_build: {J.aot_path()} is up to date")
        return 0
    try:
        path = build()
    except AotBuildError as exc:
        print(f"aot_build: not built: {exc}", file=sys.stderr)
        return 1
    print(f"aot_build: {len(J.aot_kernels())} kernels in {path} ({time.monotonic() - t0:.1f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
