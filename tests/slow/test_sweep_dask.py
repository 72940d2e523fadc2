"""A sweep on a Dask LocalCluster (2 worker processes on 127.0.0.1) gives the local run's rows.

The cluster's batches are split across tasks and workers in an order of their own; each
vehicle's flight depends on its setup and seed only, so the rows must be equal, field by field.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from sitl.noise import NoiseConfig
from sitl.scenario import load_scenario
from tools.sweep import FAULT_TYPES, SweepPlan, ato_inputs, dask_client, main, run_sweep

distributed = pytest.importorskip("distributed")

#: flights per cluster task: smaller than the plan so that it spreads over several tasks
TASK_FLIGHTS = 5
FLIGHT_S = 20.0
FAULT_START_S = 5.0
POS_NOISE_POWER = 1e-6
OBSERVER_DT_S = 0.01


def _plan() -> SweepPlan:
    base = load_scenario("rectangle_fault_free").replace(duration_s=FLIGHT_S)
    p = POS_NOISE_POWER
    base = base.replace(noise=NoiseConfig(sample_time_s=0.01, pos_power=(p, p, p)))
    return SweepPlan(base, (FAULT_TYPES["const_loss"], FAULT_TYPES["sine_0.2hz"]), (0.0, 4.0, 11.0),
                     ("normal", "pftc", "aftc"), (0, 1), FAULT_START_S, 1.0)


@pytest.mark.slow
@pytest.mark.usefixtures("batch_kernel_in_cache")
def test_local_cluster_rows_equal_local_rows() -> None:
    from companion.bounds import load_bounds

    plan = _plan()
    ato = ato_inputs(plan.base.vehicle, load_bounds("pelican", plan.base.vehicle).observer, OBSERVER_DT_S)
    local, _, _ = run_sweep(plan, ato, progress=False)
    with dask_client(None, 2) as client:
        assert len(client.scheduler_info()["workers"]) == 2
        assert client.scheduler.address.startswith("tcp://127.0.0.1:")
        remote, _, res = run_sweep(plan, ato, progress=False, client=client, batch=TASK_FLIGHTS)
    n = len(plan.setups())
    assert n > TASK_FLIGHTS * 2  # several tasks, so the split is exercised
    assert res.n == n and len(remote) == n
    # as text: a NaN (no crash, never beyond the limit) equals only itself as an object
    assert [json.dumps(r) for r in remote] == [json.dumps(r) for r in local]
    # the grid is not degenerate: some flights tolerate their fault and some do not
    assert {r["tolerated"] for r in local} == {True, False}


@pytest.mark.slow
@pytest.mark.usefixtures("batch_kernel_in_cache")
def test_cli_workers_writes_the_same_results(tmp_path: Path) -> None:
    args = ["--magnitudes", "0", "11", "--faults", "const_loss", "--seeds", "1", "--duration-s", "10",
            "--fault-start-s", "4", "--no-progress"]
    assert main([*args, "--out", str(tmp_path / "local")]) == 0
    assert main([*args, "--out", str(tmp_path / "cluster"), "--workers", "2", "--batch", "2"]) == 0
    local = (tmp_path / "local" / "results.csv").read_text()
    assert (tmp_path / "cluster" / "results.csv").read_text() == local
    assert local.count("\n") == 1 + 2 * 3
