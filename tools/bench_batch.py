"""Benchmark of the batched simulator: flights of 300 s at 1 kHz physics per second of wall time.

``python -m tools.bench_batch [--sizes 10 100 400] [--duration-s 300] [--controller normal]
[--fault-n 0] [--baseline DIR] [--rounds 3] [--profile]``

Owns: timing :func:`sitl.batch.run_batch` on the §5.2 rectangle (position noise, like the sweep;
fault-free unless ``--fault-n`` puts a constant thrust loss on from a fifth of the flight) at a
few batch sizes. Must not touch: the simulator. The first call compiles the kernel (or loads
numba's cache); it is timed separately and left out of the rates.

It prints wall-clock rates and, beside them, the process CPU time: on a shared machine the
wall rate depends on what else runs; flights per CPU-second × cores is what an idle machine gives.

``--baseline DIR``: an A/B in one run. DIR is another checkout of the project with its own
``.venv`` (e.g. ``git worktree add /tmp/base HEAD~3 && make -C /tmp/base .venv/.installed-stamp``;
without one this interpreter is used). Every measurement runs in a fresh interpreter, alternating
between DIR and this tree (each tree's kernels compiled into its cache first, :func:`prime`),
through the same code (:data:`MEASURE`, which uses only the API both trees have); the best of the
rounds of each tree, CPU and wall apart, is compared as a ratio (this host's speed drifts during
a day, alternating rounds see the same drift). The two trees' outcomes of the same flights are
compared bit for bit (a SHA-256 of every per-vehicle outcome array), and where they differ, by
the largest relative difference (:func:`outcome_difference`).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sitl.scenario import load_scenario

HERE = Path(__file__).resolve().parents[1]
#: outcomes below this magnitude are compared absolutely (their unit), the others relatively
ABS_FLOOR = 1e-3
#: --profile flies the control law at its rate divided by this, to see its cost per control tick
SLOW_CONTROL_DIVISOR = 5

#: The measurement, run as the body of ``python -c`` in either tree (so only what both trees'
#: sitl.batch, sitl.scenario, sitl.noise, sitl.faults and tools.sweep offer). ``ARGS`` is set before
#: it runs; it prints one JSON line per batch size.
MEASURE = """
import dataclasses, hashlib, json, os, time
import numpy as np
from sitl.batch import JIT_ACTIVE, VehicleSetup, run_batch, warm_up
from sitl.faults import Fault
from sitl.noise import NoiseConfig
from sitl.scenario import load_scenario

t_compile = warm_up()
a = ARGS
sc = load_scenario("rectangle_fault_free")
power = 1e-6 if a.get("noise", True) else 0.0
sc = sc.replace(duration_s=a["duration_s"], noise=NoiseConfig(sample_time_s=0.01, pos_power=(power,) * 3),
                rates=dataclasses.replace(sc.rates, control_hz=a.get("control_hz", sc.rates.control_hz),
                                          integrator=a.get("integrator", sc.rates.integrator)))
faults = ()
if a["fault_n"]:
    faults = (Fault(target="thrust", kind="offset", amplitude=-a["fault_n"], start_s=a["duration_s"] / 5.0),)
ato = None
if a["controller"] == "aftc":
    from companion.bounds import load_bounds
    from tools.sweep import ato_inputs
    ato = ato_inputs(sc.vehicle, load_bounds(sc.vehicle.name, sc.vehicle).observer, 0.01)
for n in a["sizes"]:
    setups = [VehicleSetup(a["controller"], faults, seed) for seed in range(n)]
    w0, c0 = time.monotonic(), time.process_time()
    r = run_batch(sc, setups, ato=ato)
    wall, cpu = time.monotonic() - w0, time.process_time() - c0
    h = hashlib.sha256()
    outcomes = {}
    for f in ("crashed", "crash_time_s", "max_pos_err_m", "rms_pos_err_m", "first_exceed_s", "max_tilt_rad",
              "saturated_frac", "final_state"):
        h.update(np.ascontiguousarray(getattr(r, f)).tobytes())
        outcomes[f] = np.asarray(getattr(r, f), dtype=float).ravel().tolist()
    print(json.dumps({"n": n, "wall_s": wall, "cpu_s": cpu, "vehicle_ticks": n * sc.n_ticks,
                      "flights": n * a["duration_s"] / 300.0, "digest": h.hexdigest(),
                      "outcomes": outcomes, "compile_s": t_compile, "jit": JIT_ACTIVE}), flush=True)
"""


def _python_of(tree: Path) -> str:
    """The tree's own interpreter (its venv has its dependencies and numba cache), else this one."""
    own = tree / ".venv" / "bin" / "python"
    return str(own) if own.exists() else sys.executable


def measure_in(tree: Path, args: dict[str, Any]) -> list[dict[str, Any]]:
    """:data:`MEASURE` in a fresh interpreter with ``tree`` first on the path."""
    code = f"ARGS = {args!r}\n{MEASURE}"
    env = dict(os.environ, PYTHONPATH=str(tree))
    out = subprocess.run([_python_of(tree), "-c", code], cwd=tree, env=env, check=True,
                         capture_output=True, text=True).stdout
    return [json.loads(line) for line in out.splitlines() if line.startswith("{")]


def prime(tree: Path) -> None:
    """Compile the tree's kernels into numba's cache in a process of their own. Why: a process
    that compiled the batch kernel itself flies it with last bits (~1e-19 m in the error metrics)
    other than a process that loads the same kernel from the cache, and every sweep after the
    install loads it from the cache; the measured processes then all do."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    subprocess.run([_python_of(tree), "-c", "from sitl.batch import warm_up; warm_up()"], cwd=tree, env=env,
                   check=True, capture_output=True)


def outcome_difference(a: dict[str, list[float]], b: dict[str, list[float]]) -> tuple[float, str]:
    """The largest relative difference between two runs' per-vehicle outcomes (NaN = NaN; an
    absolute difference where the value is ~0, below :data:`ABS_FLOOR`), and the outcome where
    it is; inf when a flag (crashed) or a NaN pattern differs."""
    worst, where = 0.0, ""
    for name, xs in a.items():
        x, y = np.asarray(xs), np.asarray(b[name])
        if x.shape != y.shape or not np.array_equal(np.isnan(x), np.isnan(y)):
            return math.inf, name
        ok = ~np.isnan(x)
        d = np.abs(x[ok] - y[ok]) / np.maximum(np.abs(x[ok]), ABS_FLOOR) if ok.any() else np.zeros(1)
        if d.size and float(d.max()) > worst:
            worst, where = float(d.max()), name
    return worst, where


def _ns_per_tick(row: dict[str, Any]) -> float:
    return float(row["cpu_s"]) / float(row["vehicle_ticks"]) * 1e9


def ab(baseline: Path, args: dict[str, Any], rounds: int) -> None:
    print(f"A/B: baseline {baseline} vs current {HERE}, {rounds} alternating rounds, best of each; "
          f"{args['controller']} controller, {args['duration_s']:g} s flights"
          + (f", {args['fault_n']:g} N thrust loss" if args["fault_n"] else "")
          + f"; load average {os.getloadavg()[0]:.2f}")
    for tree in (baseline, HERE):
        prime(tree)
    best: dict[tuple[str, int], dict[str, Any]] = {}
    digests: dict[tuple[str, int], set[str]] = {}
    outcomes: dict[tuple[str, int], dict[str, list[float]]] = {}
    for _ in range(rounds):
        for label, tree in (("baseline", baseline), ("current", HERE)):
            for row in measure_in(tree, args):
                key = (label, int(row["n"]))
                digests.setdefault(key, set()).add(str(row["digest"]))
                outcomes[key] = row.pop("outcomes")
                if key not in best or _ns_per_tick(row) < _ns_per_tick(best[key]):
                    best[key] = {**row, "wall_s": min(row["wall_s"], best.get(key, row)["wall_s"])}
                else:
                    best[key]["wall_s"] = min(best[key]["wall_s"], row["wall_s"])
    print(f"{'batch':>6} {'ns/vehicle-tick (cpu) base':>27} {'current':>8} {'speed ratio':>12}"
          f" {'flights/s (wall) base':>22} {'current':>8} {'outcomes':>10}")
    for n in args["sizes"]:
        b, c = best[("baseline", n)], best[("current", n)]
        same = digests[("baseline", n)] == digests[("current", n)] and len(digests[("current", n)]) == 1
        nb, nc = _ns_per_tick(b), _ns_per_tick(c)
        if same:
            verdict = "identical"
        else:
            rel, where = outcome_difference(outcomes[("baseline", n)], outcomes[("current", n)])
            verdict = f"differ: max {rel:.1e} ({where})"
        print(f"{n:>6} {nb:>27.1f} {nc:>8.1f} {nb / nc:>11.2f}x"
              f" {b['flights'] / b['wall_s']:>22.1f} {c['flights'] / c['wall_s']:>8.1f}  {verdict}")
    print(f"load average at the end {os.getloadavg()[0]:.2f}")


def profile(args: dict[str, Any], trees: Sequence[tuple[str, Path]], rounds: int) -> None:
    """Where a vehicle-tick's CPU goes, from the same flights at other settings: without noise
    (its draws and what noisy inputs cost the laws), the control law at a fifth of its rate (its
    cost per control tick), RK2 for RK4 (the cost of two of eq. 1's stages). Each setting's best
    of ``rounds``, the trees (this one, and the baseline if given) alternating."""
    n = args["sizes"][0]
    rates = load_scenario("rectangle_fault_free").rates
    low_hz = rates.control_hz // SLOW_CONTROL_DIVISOR
    cases: dict[str, dict[str, Any]] = {
        "as flown": {}, "no sensor noise": {"noise": False},
        f"control at {low_hz} Hz": {"control_hz": low_hz}, "RK2 for RK4": {"integrator": "rk2"}}
    ns: dict[tuple[str, str], float] = {}
    for _, tree in trees:
        prime(tree)
    for _ in range(rounds):
        for label, tree in trees:
            for name, extra in cases.items():
                got = _ns_per_tick(measure_in(tree, {**args, "sizes": [n], **extra})[0])
                ns[(label, name)] = min(got, ns.get((label, name), got))
    for label, _ in trees:
        for name in cases:
            print(f"{label:9s} {name:28s} {ns[(label, name)]:7.1f} ns per vehicle-tick (cpu)")
        full = ns[(label, "as flown")]
        ticks_per_control = (rates.control_hz - low_hz) / rates.physics_hz
        per_control_tick = (full - ns[(label, f"control at {low_hz} Hz")]) / ticks_per_control
        control = per_control_tick * rates.control_hz / rates.physics_hz
        rk4 = 2.0 * (full - ns[(label, "RK2 for RK4")])  # RK4 has two stages more than RK2
        noise = full - ns[(label, "no sensor noise")]
        # each cost is what removing it saves; they overlap (the noise makes the control law's
        # trigonometry take its slower paths), so they need not add up to the whole
        print(f"{label}: batch {n}, {args['controller']} controller, ns per vehicle-tick of {full:.0f}: "
              f"eq. 1 by RK4 ~{rk4:.0f}; control ~{control:.0f} (reference, cascade, allocation: "
              f"~{per_control_tick:.0f} per control tick); sensor noise ~{noise:.0f} (the draws, and what "
              "noisy inputs cost the laws); each is what removing it saves, and they overlap", flush=True)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.bench_batch", description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[10, 100, 400])
    ap.add_argument("--duration-s", type=float, default=300.0,
                    help="flight length (rates are per 300 s flight)")
    ap.add_argument("--controller", default="normal", choices=["normal", "pftc", "aftc"])
    ap.add_argument("--fault-n", type=float, default=0.0,
                    help="constant thrust loss [N] from a fifth of the flight on (0: fault-free)")
    ap.add_argument("--baseline", type=Path, default=None, help="another checkout to compare against (A/B)")
    ap.add_argument("--rounds", type=int, default=3,
                    help="alternating rounds of the A/B or the profile (default 3; best of them)")
    ap.add_argument("--profile", action="store_true",
                    help="where the CPU of a vehicle-tick goes (at the first --sizes; with --baseline, both)")
    a = ap.parse_args(argv)
    args: dict[str, Any] = {"sizes": a.sizes, "duration_s": a.duration_s, "controller": a.controller,
                            "fault_n": a.fault_n}
    if a.profile:
        trees = [("current", HERE)] + ([("baseline", a.baseline.resolve())] if a.baseline is not None else [])
        profile(args, trees, a.rounds)
        return 0
    if a.baseline is not None:
        ab(a.baseline.resolve(), args, a.rounds)
        return 0
    prime(HERE)
    rows = measure_in(HERE, args)
    cores = os.cpu_count() or 1
    print(f"jit={'numba' if rows[0]['jit'] else 'off (plain Python)'}  compile/cache load "
          f"{rows[0]['compile_s']:.1f} s  cores {cores}  load average {os.getloadavg()[0]:.2f}")
    print(f"{'batch':>6} {'wall s':>8} {'cpu s':>8} {'flights/s (wall)':>17} {'flights/cpu-s x cores':>22}"
          f" {'ns/vehicle-tick (cpu)':>22}")
    for row in rows:
        wall, cpu, flights = row["wall_s"], row["cpu_s"], row["flights"]
        print(f"{row['n']:>6} {wall:>8.2f} {cpu:>8.2f} {flights / wall:>17.1f} {cores * flights / cpu:>22.1f}"
              f" {_ns_per_tick(row):>22.0f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
