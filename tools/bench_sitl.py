"""Benchmark of the SITL core: µs per physics + control step, and the offline real-time factor.

Owns: timing only (wall clock via time.perf_counter). Targets (issue 2): <= 15 µs per 1 kHz
physics step with 500 Hz control for one vehicle, and >= 50x real time for the 300 s §5.2
rectangle offline (recording at 100 Hz included). Not a test: the numbers depend on the machine.
"""

from __future__ import annotations

import argparse
import time

from sitl.offline import run
from sitl.scenario import load_scenario
from sitl.sim import Simulator


def step_cost_us(name: str, integrator: str, n: int = 50_000, repeats: int = 5) -> float:
    sc = load_scenario(name)
    sc = sc.replace(rates=type(sc.rates)(physics_hz=sc.rates.physics_hz, control_hz=sc.rates.control_hz,
                                         output_hz=sc.rates.output_hz, integrator=integrator))  # type: ignore[arg-type]
    best = float("inf")
    for _ in range(repeats):
        sim = Simulator(sc)
        step = sim.step
        t0 = time.perf_counter()
        for _ in range(n):
            step()
        best = min(best, time.perf_counter() - t0)
    return best / n * 1e6


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="fewer steps (for CI smoke runs)")
    args = ap.parse_args(argv)
    n = 10_000 if args.quick else 50_000
    for name in ("rectangle_fault_free", "scenario1_f2"):
        for integ in ("rk4", "rk2"):
            print(f"{name:22s} {integ}: {step_cost_us(name, integ, n):6.2f} µs per physics+control step "
                  "(1 kHz physics, 500 Hz control; best of 5; target <= 15)")
    sc = load_scenario("rectangle_fault_free")
    if args.quick:
        sc = sc.replace(duration_s=30.0)
    t0 = time.perf_counter()
    tr = run(sc)
    wall = time.perf_counter() - t0
    print(f"rectangle_fault_free offline: {sc.duration_s:g} s in {wall:.2f} s wall = "
          f"{sc.duration_s / wall:.0f}x real time (target >= 50x), {len(tr.time_s)} samples recorded")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
