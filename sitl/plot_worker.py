"""A run's plots drawn in child processes while the parent flies the scenario and writes the trace.

Owns: :class:`PlotJob` (start the children before the parent's heavy imports, hand them the
trace, collect the PNG paths). Must not touch: what the figures show (:mod:`sitl.plots`), the
simulation, the trace's files.

Why: of ``python -m sitl run``'s work, importing matplotlib (~0.3 CPU s) and drawing the five
PNGs (~0.8 s) need nothing of the simulation but its finished trace, while the imports and the
compiled kernels (~0.15 s ahead of time, ~0.7 s with numba's JIT), the run (~0.1 s) and writing
the trace need nothing of matplotlib. With a second core the two halves run side by side: a
child forked at the start (after numpy, which both need, and before any kernel is loaded:
forking a process with numba's LLVM loaded is not safe) imports matplotlib while the parent
imports, loads the kernels and runs.
The parent puts the finished trace into shared memory (a memfd made before the fork: the
arrays' bytes as they are, and a short message down a pipe, so that the parent goes on to write
the trace without waiting for the child to read it); the child then forks a grandchild for
each group of figures but its own (:data:`WORKER_FIGURES`; each shares the imported matplotlib
and the mapped trace) and they draw them. With one core (or off Linux, see
:data:`_FORK_IS_SAFE`) there is nothing to overlap and the figures are drawn in the calling
process, after the trace.
"""

from __future__ import annotations

import functools
import gc
import mmap
import os
import pickle
import signal
import sys
import traceback
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from sitl.trace import Trace

#: the figures (:data:`sitl.plots.FIGURES`) each plot worker draws: the child the first group (it
#: also maps the trace and forks the others), a grandchild each other group. The five cost about
#: the same (0.14–0.17 CPU s each for a 300 s run), so two workers would draw three and two, one
#: idle while the other draws its third; three (2 + 2 + 1) on two cores share them until the last
#: figure is done, and each more process adds its own start (fork, its first drawing's caches,
#: the pages it copies) for no better balance
WORKER_FIGURES = (("trajectory",), ("altitude", "fault"), ("rotors", "attitude"))
#: forking a process that has imported system frameworks is unsafe on macOS (CPython made
#: ``spawn`` its default there for this reason; matplotlib and numpy may load them), so the
#: workers are forked on Linux only (the trace reaches them in a memfd); elsewhere the figures are
#: drawn in the calling process
_FORK_IS_SAFE = hasattr(os, "fork") and hasattr(os, "memfd_create") and sys.platform.startswith("linux")
#: the exit status of a worker interrupted by Ctrl-C (the shell's 128 + signal number)
_INTERRUPTED_EXIT = 128 + signal.SIGINT
#: the trace's pickle: protocol 5 hands its arrays' bytes out of band (PEP 574)
_PICKLE_PROTOCOL = 5
#: where each array's bytes start in the shared memory file: a multiple of a cache line [bytes]
_BUFFER_ALIGN_BYTES = 64


class PlotError(RuntimeError):
    """Drawing failed in a worker process; the message holds the worker's traceback."""


def _cores() -> int:
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def _draw_paths(tr: Trace, out_dir: Path, names: Sequence[str]) -> list[str]:
    from sitl.plots import write_plots

    return [str(p) for p in write_plots(tr, out_dir, names)]


def _split_draw(tr: Trace, out_dir: Path) -> list[str]:
    """The child's part: fork a grandchild for each group of :data:`WORKER_FIGURES` but the
    first, draw that one, wait for them all; the paths of all, in :data:`sitl.plots.FIGURES`'
    order."""
    from sitl.plots import FIGURES

    mine, *others = WORKER_FIGURES
    workers: list[tuple[int, int]] = []  # (pid, read end of its reply pipe)
    paths: list[str] = []
    errors: list[str] = []
    try:
        for names in others:
            read_fd, write_fd = os.pipe()
            pid = os.fork()
            if pid == 0:  # a grandchild
                os.close(read_fd)
                _reply_and_exit(write_fd, functools.partial(_draw_paths, tr, out_dir, names))
            os.close(write_fd)
            workers.append((pid, read_fd))
        paths += _draw_paths(tr, out_dir, mine)
    finally:
        for pid, read_fd in workers:
            status, value = _read_reply(read_fd)
            os.waitpid(pid, 0)
            if status == "ok":
                paths += value
            else:
                errors.append(str(value))
    if errors:
        raise PlotError("\n".join(errors))
    by_name = {Path(p).stem: p for p in paths}
    return [by_name[n] for n in FIGURES]


def _read_reply(read_fd: int) -> tuple[str, Any]:
    """The ``(status, value)`` a worker sent down its pipe (:func:`_reply_and_exit`)."""
    with os.fdopen(read_fd, "rb") as r:
        try:
            reply: tuple[str, Any] = pickle.load(r)
        except EOFError:
            return "error", "a plot worker ended without an answer"
    return reply


def _reply_and_exit(write_fd: int, work: Callable[[], list[str]]) -> None:
    """Run ``work`` (returning the paths drawn), send ``("ok", paths)`` or
    ``("error", traceback)`` down ``write_fd`` and leave the process at once (a forked child
    must not run the parent's exit handlers nor flush its copies of the parent's buffers)."""
    try:
        reply: tuple[str, object] = ("ok", work())
    except KeyboardInterrupt:
        os._exit(_INTERRUPTED_EXIT)
    except BaseException:  # noqa: BLE001 - every failure goes back to the parent as text
        reply = ("error", traceback.format_exc())
    try:
        with os.fdopen(write_fd, "wb") as w:
            pickle.dump(reply, w)
    finally:
        os._exit(0)


def _aligned(offset: int) -> int:
    return -(-offset // _BUFFER_ALIGN_BYTES) * _BUFFER_ALIGN_BYTES


def _pwrite_all(fd: int, data: bytes | memoryview, offset: int) -> None:
    view = memoryview(data).cast("B")
    while view:
        written = os.pwrite(fd, view, offset)
        view, offset = view[written:], offset + written


def _put_trace(fd: int, tr: Trace) -> bytes:
    """Write ``tr`` into the memory file ``fd``: its pickle, with the arrays' bytes out of band
    (each at an aligned offset after it); return the message that says where each part lies."""
    buffers: list[pickle.PickleBuffer] = []
    header = pickle.dumps(tr, protocol=_PICKLE_PROTOCOL, buffer_callback=buffers.append)
    raws = [b.raw() for b in buffers]
    spans = []
    end = _aligned(len(header))
    for raw in raws:
        spans.append((end, raw.nbytes))
        end = _aligned(end + raw.nbytes)
    os.ftruncate(fd, end)
    _pwrite_all(fd, header, 0)
    for (offset, _), raw in zip(spans, raws, strict=True):
        _pwrite_all(fd, raw, offset)
    return pickle.dumps((len(header), spans))


def _get_trace(fd: int, message: bytes) -> Trace:
    """The trace :func:`_put_trace` wrote into ``fd``, its arrays on the file's pages (mapped
    copy-on-write: nothing copied, and no writer can reach the parent's file)."""
    header_bytes, spans = pickle.loads(message)
    view = memoryview(mmap.mmap(fd, os.fstat(fd).st_size, access=mmap.ACCESS_COPY))
    tr: Trace = pickle.loads(view[:header_bytes], buffers=[view[o:o + n] for o, n in spans])
    return tr


def _child(read_fd: int, write_fd: int, trace_fd: int, out_dir: Path) -> None:
    def work() -> list[str]:
        import sitl.plots  # noqa: F401  # matplotlib, while the parent loads the kernels

        # drawing makes cyclic garbage (artists and their figure); the objects imported so far
        # are not garbage and are kept out of the collections (the permanent generation)
        gc.enable()
        gc.freeze()

        with os.fdopen(read_fd, "rb") as r:
            message = r.read()
        if not message:  # the parent ended without a trace (bad scenario, Ctrl-C)
            os._exit(0)
        tr = _get_trace(trace_fd, message)
        os.close(trace_fd)
        return _split_draw(tr, out_dir)

    _reply_and_exit(write_fd, work)


class PlotJob:
    """The PNGs of one run into ``out_dir``: :meth:`submit` the trace, then :meth:`paths`.
    :meth:`close` (or the context manager) ends a child that never got a trace."""

    def __init__(self, out_dir: str | Path) -> None:
        self._out = Path(out_dir)
        self._trace: Trace | None = None  # the trace to draw here (no worker)
        self._submitted = False
        self._pid: int | None = None
        self._to_child: int | None = None
        self._from_child: int | None = None
        self._trace_fd: int | None = None
        if _cores() >= 2 and _FORK_IS_SAFE:
            self._fork()

    def _fork(self) -> None:
        to_r, to_w = os.pipe()
        from_r, from_w = os.pipe()
        trace_fd = os.memfd_create("mavftc-trace", os.MFD_CLOEXEC)
        sys.stdout.flush()
        sys.stderr.flush()
        pid = os.fork()
        if pid == 0:
            os.close(to_w)
            os.close(from_r)
            _child(to_r, from_w, trace_fd, self._out)
        os.close(to_r)
        os.close(from_w)
        self._pid, self._to_child, self._from_child, self._trace_fd = pid, to_w, from_r, trace_fd

    @property
    def in_worker(self) -> bool:
        """The figures are drawn in child processes."""
        return self._pid is not None

    def submit(self, tr: Trace) -> None:
        """Hand over the finished trace; with a worker the drawing starts now."""
        self._submitted = True
        if self._to_child is None:
            self._trace = tr
            return
        assert self._trace_fd is not None
        # the arrays into shared memory, a short message down the pipe: nothing here waits
        # for the child to read (it may still be importing matplotlib)
        message = _put_trace(self._trace_fd, tr)
        os.close(self._trace_fd)
        self._trace_fd = None
        with os.fdopen(self._to_child, "wb") as w:
            self._to_child = None
            w.write(message)

    def paths(self) -> list[Path]:
        """Wait for the figures; their paths in :data:`sitl.plots.FIGURES`' order. Raises
        :class:`PlotError` if a worker failed."""
        if not self._submitted:
            raise PlotError("no trace submitted")
        if self._trace is not None:
            from sitl.plots import write_plots

            return write_plots(self._trace, self._out)
        assert self._from_child is not None
        from_child, self._from_child = self._from_child, None
        status, value = _read_reply(from_child)
        self._reap()
        if status != "ok":
            raise PlotError(value)
        return [Path(p) for p in value]

    def _reap(self) -> None:
        if self._pid is not None:
            os.waitpid(self._pid, 0)
            self._pid = None

    def close(self) -> None:
        """End the workers: a child still running (the caller failed before :meth:`paths`) is
        stopped, its figures being of no use."""
        if self._pid is not None and self._from_child is not None:
            os.kill(self._pid, signal.SIGTERM)
        for fd in (self._to_child, self._from_child, self._trace_fd):
            if fd is not None:
                os.close(fd)
        self._to_child = self._from_child = self._trace_fd = None
        self._reap()

    def __enter__(self) -> PlotJob:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
