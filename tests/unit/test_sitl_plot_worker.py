"""The plot workers of ``python -m sitl run``: the same PNGs as drawn in-process, failures come
back as PlotError, no worker outlives its job.

What is checked: the PNGs a PlotJob's workers draw are byte-identical to write_plots' in the
calling process, in the same order; a worker's exception reaches the parent with its traceback;
a job closed without a trace (a bad scenario) leaves no child behind; the trace reaches the
workers through shared memory whole and uncopied, and handing it over does not wait for the
child to read it; the command line writes the trace, events and five PNGs and prints them as
before.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from sitl import plot_worker, plots
from sitl.offline import run
from sitl.scenario import load_scenario
from sitl.trace import Trace

REPO = Path(__file__).resolve().parents[2]
needs_fork = pytest.mark.skipif(not plot_worker._FORK_IS_SAFE or plot_worker._cores() < 2,
                                reason="the workers are forked on Linux with two cores only")


@pytest.fixture(scope="module")
def trace() -> Trace:
    return run(load_scenario("scenario1_f2").replace(duration_s=40.0))


def _children() -> set[int]:
    """Direct children of this process (from /proc)."""
    me = os.getpid()
    kids = set()
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == me:
                kids.add(int(d.name))
    return kids


@needs_fork
def test_workers_draw_the_same_pngs_in_order(trace: Trace, tmp_path: Path) -> None:
    before = _children()
    with plot_worker.PlotJob(tmp_path / "workers") as job:
        assert job.in_worker
        job.submit(trace)
        got = job.paths()
    assert _children() == before
    ref = plots.write_plots(trace, tmp_path / "here")
    assert [p.name for p in got] == [p.name for p in ref] == [f"{n}.png" for n in plots.FIGURES]
    for a, b in zip(got, ref, strict=True):
        assert a.read_bytes() == b.read_bytes(), a.name


@needs_fork
def test_a_workers_failure_reaches_the_parent(tmp_path: Path) -> None:
    bad = Trace(name="bad", time_s=np.zeros(3), state=np.zeros((3, 2)), measured=np.zeros((3, 12)),
                reference_pos_m=np.zeros((3, 3)), u_cmd=np.zeros((3, 4)),
                rotor_cmd_omega_sq=np.zeros((3, 4)), rotor_omega_rad_s=np.zeros((3, 4)),
                rotor_omega_sq_eff=np.zeros((3, 4)), fault_u_offset=np.zeros((3, 4)),
                fault_rotor_omega_sq_offset=np.zeros((3, 4)), fault_rotor_effectiveness=np.ones((3, 4)),
                flags=np.zeros((3, 3)))  # a state of 2 columns: no z to plot
    before = _children()
    with plot_worker.PlotJob(tmp_path) as job, pytest.raises(plot_worker.PlotError, match="IndexError"):
        job.submit(bad)
        job.paths()
    assert _children() == before


@needs_fork
def test_a_job_closed_without_a_trace_leaves_no_child(tmp_path: Path) -> None:
    before = _children()
    job = plot_worker.PlotJob(tmp_path)
    assert _children() - before
    job.close()
    assert _children() == before
    assert not list(tmp_path.iterdir())


def test_the_workers_draw_every_figure_once() -> None:
    drawn = [name for names in plot_worker.WORKER_FIGURES for name in names]
    assert sorted(drawn) == sorted(plots.FIGURES)


def test_the_trace_goes_through_shared_memory_whole_and_uncopied(trace: Trace) -> None:
    fd = os.memfd_create("test-trace")
    try:
        message = plot_worker._put_trace(fd, trace)
        got = plot_worker._get_trace(fd, message)
        assert len(message) < 4096  # a pipe takes it without waiting for its reader
        assert got.name == trace.name and got.events == trace.events
        for key in Trace._ARRAYS:
            a, b = getattr(got, key), getattr(trace, key)
            assert np.array_equal(a, b) and a.dtype == b.dtype and a.shape == b.shape, key
            assert not a.flags.owndata and a.flags.writeable, key  # on the mapped pages
            assert a.ctypes.data % plot_worker._BUFFER_ALIGN_BYTES == 0, key
        got.state[:] = -1.0  # copy-on-write: the file keeps the parent's trace
        assert np.array_equal(plot_worker._get_trace(fd, message).state, trace.state)
    finally:
        os.close(fd)


@needs_fork
def test_submitting_does_not_wait_for_the_child(trace: Trace, tmp_path: Path,
                                                monkeypatch: pytest.MonkeyPatch) -> None:
    """A child that never reads (still importing, say): the hand-over returns all the same."""
    def stuck_child(*args: object) -> None:
        signal.pause()
        os._exit(0)

    monkeypatch.setattr(plot_worker, "_child", stuck_child)
    before = _children()
    with plot_worker.PlotJob(tmp_path) as job:
        submit = threading.Thread(target=job.submit, args=(trace,), daemon=True)
        submit.start()
        submit.join(timeout=60.0)
        assert not submit.is_alive()
    assert _children() == before


def test_without_a_second_core_the_figures_are_drawn_here(trace: Trace, tmp_path: Path,
                                                          monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(plot_worker, "_cores", lambda: 1)
    before = _children()
    with plot_worker.PlotJob(tmp_path) as job:
        assert not job.in_worker and _children() == before
        job.submit(trace)
        assert [p.name for p in job.paths()] == [f"{n}.png" for n in plots.FIGURES]


def test_the_command_writes_trace_events_and_plots(trace: Trace, tmp_path: Path) -> None:
    r = subprocess.run([sys.executable, "-m", "sitl", "run", "scenario1_f2", "--duration", "40",
                        "--out", str(tmp_path)], cwd=REPO, capture_output=True, text=True, timeout=300,
                       env=dict(os.environ, PYTHONPATH=str(REPO)))
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[0].startswith("scenario1_f2: 40 s simulated in ")
    assert lines[-6] == f"trace: {tmp_path / 'trace.npz'}"
    assert lines[-5:] == [f"plot:  {tmp_path / n}.png" for n in plots.FIGURES]
    saved = Trace.load(tmp_path)
    assert np.array_equal(saved.state, trace.state) and saved.events == trace.events
    ref = plots.write_plots(trace, tmp_path / "ref")
    for p in ref:
        assert (tmp_path / p.name).read_bytes() == p.read_bytes(), p.name


def test_the_command_with_a_bad_scenario_leaves_no_worker(tmp_path: Path) -> None:
    r = subprocess.run([sys.executable, "-m", "sitl", "run", "no_such_scenario", "--out", str(tmp_path)],
                       cwd=REPO, capture_output=True, text=True, timeout=120,
                       env=dict(os.environ, PYTHONPATH=str(REPO)))
    assert r.returncode == 2 and "sitl run: bad scenario no_such_scenario" in r.stderr
    assert not tmp_path.exists() or not list(tmp_path.iterdir())


@pytest.mark.parametrize("cores", [1, 2])
def test_paths_before_a_trace_is_an_error_not_a_wait(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                     cores: int) -> None:
    monkeypatch.setattr(plot_worker, "_cores", lambda: cores)
    before = _children()
    with plot_worker.PlotJob(tmp_path) as job, pytest.raises(plot_worker.PlotError, match="no trace"):
        job.paths()
    assert _children() == before
