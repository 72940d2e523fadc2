"""``mavftc-compile`` (``python -m tools.compile_kernels``): every numba kernel compiled once, into the cache.

Owns: calling the compile entry points in order — the Simulator's tick kernels
(:func:`sitl.sim.compile_kernels`), the companion's observer (:func:`companion.observers.compile_kernel`)
and the batched simulator (:func:`sitl.batch.warm_up`) into numba's cache, then the ahead-of-time
module of the kernels called from Python (``companion.model.aot_build``, in a process of its own),
then the packages' bytecode, and printing what each took. On a fresh
checkout that is minutes of CPU (docs/performance.md); ``make`` runs it once at install, so that a
first test, demo or sweep loads the kernels from numba's cache (< 1 s) instead of compiling them
under a start-up timeout. Must not touch: the kernels themselves.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable, Sequence


def _observer() -> float:
    from companion.observers import compile_kernel

    t0 = time.monotonic()
    compile_kernel()
    return time.monotonic() - t0


def _simulator() -> float:
    from sitl.sim import compile_kernels

    return compile_kernels()


def _batch() -> float:
    from sitl.batch import warm_up

    return warm_up()


def _ahead_of_time() -> float:
    """The ahead-of-time module, built in a child process (the build compiles without numba's
    cache and with pycc's code generator adjusted, which this process must not be left with).
    Without a C compiler it is not built and says why; every kernel then runs through the JIT."""
    import os
    import subprocess

    from companion.model.jit import AOT_ENV

    t0 = time.monotonic()
    env = {k: v for k, v in os.environ.items() if k != AOT_ENV}
    done = subprocess.run([sys.executable, "-m", "companion.model.aot_build"], env=env, check=False)
    if done.returncode != 0:
        print("mavftc-compile: the ahead-of-time module was not built; kernels run through numba's JIT "
              "(each process pays numba's start-up, ~0.6 s)", file=sys.stderr, flush=True)
    return time.monotonic() - t0


#: the packages whose bytecode is written once here: an editable install has none, and where
#: PYTHONDONTWRITEBYTECODE is set no process writes it, so each would compile the sources at every
#: start (the dialect module alone is 1.8 MB: 0.2–0.7 s). Python reads it whatever that variable
#: says, and ignores it once its source changes.
BYTECODE_PACKAGES = ("companion", "sitl", "tools")


def _bytecode() -> float:
    import compileall

    from companion.model.jit import SOURCE_ROOT

    t0 = time.monotonic()
    for name in BYTECODE_PACKAGES:
        if (SOURCE_ROOT / name).is_dir():
            compileall.compile_dir(SOURCE_ROOT / name, quiet=1)  # a read-only install: pip wrote it
    return time.monotonic() - t0


#: what is compiled, in this order (the batch reuses the observer's and the tick's kernels)
STEPS: tuple[tuple[str, Callable[[], float]], ...] = (
    ("simulator tick (sitl.sim.compile_kernels)", _simulator),
    ("observer (companion.observers.compile_kernel)", _observer),
    ("batched simulator (sitl.batch.warm_up)", _batch),
    ("ahead-of-time module (companion.model.aot_build)", _ahead_of_time),
    ("bytecode (compileall of " + ", ".join(BYTECODE_PACKAGES) + ")", _bytecode),
)


def pair_kernels() -> float:
    """Compile (or load) what a SITL and a companion process load at start-up; returns seconds.

    A caller about to start many of them at once does this first: otherwise each compiles the
    same kernels in parallel, and their start-up outlasts the pair's watchdogs."""
    return sum(step() for _, step in STEPS[:2])


def main(argv: Sequence[str] | None = None) -> int:
    argparse.ArgumentParser(prog="mavftc-compile", description=__doc__.split("\n")[0]).parse_args(argv)
    import os

    from companion.model.jit import AOT_ENV

    # numba's cache is what the steps fill: with an ahead-of-time module of these sources already
    # there, their warm-up calls would run it and compile nothing (read at the first call)
    os.environ[AOT_ENV] = "0"
    total_s = 0.0
    for what, step in STEPS:
        took_s = step()
        total_s += took_s
        print(f"mavftc-compile: {what}: {took_s:.1f} s", file=sys.stderr, flush=True)
    print(f"mavftc-compile: kernels compiled or loaded from numba's cache in {total_s:.1f} s", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
