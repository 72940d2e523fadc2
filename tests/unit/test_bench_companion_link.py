"""tools.bench_companion_link's A/B: a baseline tree's link (its own steady path, bound to its own
compiled kernel) runs beside the working tree's in one process and makes every sample."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from companion.model import jit
from companion.model.jit import JIT_ACTIVE
from companion.model.vehicle import load_profile
from tools import bench_companion_link as bench

REPO = Path(__file__).resolve().parents[2]
#: enough frames for two of the benchmark's alternating chunks each
SAMPLES = 600


@pytest.mark.skipif(not JIT_ACTIVE, reason="the steady path is compiled")
def test_the_ab_runs_a_baseline_tree_beside_this_one() -> None:
    base = bench.load_baseline(REPO)
    aot = bench.baseline_aot(REPO)
    bench.bind_baseline_kernels(base, aot)
    steady = base["link.steady"]
    assert steady is not sys.modules["companion.link.steady"]  # the baseline's own copy
    if aot is not None:  # the baseline's hot call site binds the baseline's own compiled kernel
        kernel = jit.kernel_of(steady.steady_datagram)  # a Kernel, or numba's dispatcher once numba is live
        assert kernel is not None
        assert steady.fast_callable(steady.steady_datagram) is getattr(aot, kernel.symbol)
    res = bench.bench_ab(load_profile("pelican"), SAMPLES, 500.0, REPO)
    assert res["baseline"]["samples_made"] == SAMPLES
    assert res["current"]["samples_made"] == SAMPLES
    assert res["ratio_p50"] > 0.0


@pytest.mark.skipif(not JIT_ACTIVE, reason="the steady path is compiled")
def test_the_whole_round_ab_runs_the_live_loop_on_a_link_that_sends() -> None:
    res = bench.bench_ab(load_profile("pelican"), SAMPLES, 500.0, REPO, whole_round=True)
    base, cur = res["baseline"], res["current"]
    assert base["samples_made"] == cur["samples_made"] == SAMPLES
    # the schedule ran: HEARTBEATs (one a second of the clock the frames advance) and FTC_STATUS
    assert cur["messages_out"] > 0
    assert base["messages_out"] == cur["messages_out"]  # one tree on both sides: the same sends
