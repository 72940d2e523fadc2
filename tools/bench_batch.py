"""Benchmark of the batched simulator: flights of 300 s at 1 kHz physics per second of wall time.

``python -m tools.bench_batch [--sizes 10 100 400] [--duration-s 300] [--controller normal]``

Owns: timing :func:`sitl.batch.run_batch` on the §5.2 rectangle (fault-free, position noise,
like the sweep) at a few batch sizes. Must not touch: the simulator. The first call compiles the
kernel (or loads numba's cache); it is timed separately and left out of the rates.

It prints wall-clock rates and, beside them, the process CPU time: on a shared machine the
wall rate depends on what else runs; flights per CPU-second × cores is what an idle machine gives.
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Sequence

from sitl.batch import JIT_ACTIVE, VehicleSetup, run_batch, warm_up
from sitl.noise import NoiseConfig
from sitl.scenario import load_scenario


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.bench_batch", description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[10, 100, 400])
    ap.add_argument("--duration-s", type=float, default=300.0,
                    help="flight length (rates are per 300 s flight)")
    ap.add_argument("--controller", default="normal", choices=["normal", "pftc"])
    a = ap.parse_args(argv)
    t_compile = warm_up()
    sc = load_scenario("rectangle_fault_free").replace(
        duration_s=a.duration_s, noise=NoiseConfig(sample_time_s=0.01, pos_power=(1e-6, 1e-6, 1e-6)))
    cores = os.cpu_count() or 1
    scale = a.duration_s / 300.0
    print(f"jit={'numba' if JIT_ACTIVE else 'off (plain Python)'}  compile/cache load {t_compile:.1f} s  "
          f"cores {cores}  load average {os.getloadavg()[0]:.2f}")
    print(f"{'batch':>6} {'wall s':>8} {'cpu s':>8} {'flights/s (wall)':>17} {'flights/cpu-s x cores':>22}"
          f" {'ns/vehicle-tick (cpu)':>22}")
    for n in a.sizes:
        setups = [VehicleSetup(a.controller, (), seed) for seed in range(n)]
        w0, c0 = time.monotonic(), time.process_time()
        run_batch(sc, setups)
        wall, cpu = time.monotonic() - w0, time.process_time() - c0
        flights = n * scale
        print(f"{n:>6} {wall:>8.2f} {cpu:>8.2f} {flights / wall:>17.1f} {cores * flights / cpu:>22.1f}"
              f" {cpu / (n * sc.n_ticks) * 1e9:>22.0f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
