"""Benchmark of the SITL core: µs per physics + control step, and the offline real-time factor.

Owns: timing only (wall clock via time.perf_counter). Figures: µs per ``Simulator.step`` (the
per-tick path: 1 kHz physics, 500 Hz control), the 300 s §5.2 rectangle offline inside the
process (``sitl.offline.run``: the compiled ticks, recording at 100 Hz included; target
>= 1,000x real time) and ``python -m sitl run`` of it as a whole command (start-up, kernel
load, run, trace, plots; target >= 300x). Not a test: the numbers depend on the machine.

``--baseline DIR``: an A/B in one run. DIR is another checkout of the project (e.g.
``git worktree add /tmp/base HEAD~3``); each measurement runs in a fresh subprocess, alternating
between DIR and this tree, and the best of the rounds of each is compared as a ratio (this
host's speed drifts ~1.5× during a day; alternating rounds see the same drift).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from sitl.offline import run
from sitl.scenario import load_scenario
from sitl.sim import Simulator

HERE = Path(__file__).resolve().parents[1]
STEP_CASES = (("rectangle_fault_free", "rk4"), ("rectangle_fault_free", "rk2"),
              ("scenario1_f2", "rk4"), ("scenario1_f2", "rk2"))


def step_cost_us(name: str, integrator: str, n: int = 50_000, repeats: int = 5) -> float:
    """Best-of-``repeats`` µs per Simulator.step over ``n`` ticks (after 1,000 warm-up ticks).

    A scenario's faults are moved to start at 0 s, so a faulted scenario is timed with its
    fault acting (scenario1_f2's starts at 75 s, after the timed window)."""
    import dataclasses

    sc = load_scenario(name)
    if sc.faults:
        sc = sc.replace(faults=tuple(dataclasses.replace(f, start_s=0.0, end_s=None) for f in sc.faults))
    sc = sc.replace(rates=type(sc.rates)(physics_hz=sc.rates.physics_hz, control_hz=sc.rates.control_hz,
                                         output_hz=sc.rates.output_hz, integrator=integrator))  # type: ignore[arg-type]
    best = float("inf")
    for _ in range(repeats):
        sim = Simulator(sc)
        step = sim.step
        for _ in range(1000):
            step()
        t0 = time.perf_counter()
        for _ in range(n):
            step()
        best = min(best, time.perf_counter() - t0)
    return best / n * 1e6


def command_s(tree: Path = HERE, plots: bool = True) -> tuple[float, float]:
    """(wall seconds, CPU seconds) of ``python -m sitl run rectangle_fault_free`` (the whole
    command) from ``tree``, in a fresh interpreter. The CPU is user + system time of the command
    and every process it started (its plot workers included)."""
    import tempfile

    with tempfile.TemporaryDirectory() as out:
        cmd = [sys.executable, "-m", "sitl", "run", "rectangle_fault_free", "--out", out,
               *([] if plots else ["--no-plots"])]
        before = _children_cpu_s()
        t0 = time.perf_counter()
        subprocess.run(cmd, cwd=tree, check=True, capture_output=True,
                       env=dict(os.environ, PYTHONPATH=str(tree)))
        wall = time.perf_counter() - t0
        return wall, _children_cpu_s() - before


def _children_cpu_s() -> float:
    """User + system seconds of this process's ended (and waited-for) descendants so far."""
    import resource

    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


#: one run of the rectangle with each part of ``python -m sitl run`` timed in turn (CPU time of
#: the process: on a shared machine its wall time is mostly the neighbours'), in one process and
#: without overlap (what each part costs, not how they overlap): printed as ``seconds part``
#: lines. Uses only what both trees of an A/B have.
_STAGES_CODE = """
import time, tempfile
t = [time.process_time()]
def mark(): t.append(time.process_time())
from sitl.offline import run
from sitl.scenario import load_scenario
mark()
sc = load_scenario("rectangle_fault_free")
from sitl.sim import Simulator
Simulator(sc.replace(duration_s=0.01), per_tick_kernels=False)
mark()
tr = run(sc)
mark()
out = tempfile.mkdtemp()
tr.save(out)
mark()
import sitl.plots
mark()
sitl.plots.write_plots(tr, out)
mark()
names = ("imports: sitl, numpy (+numba)", "kernels loaded", "run", "trace written",
         "matplotlib imported", "plots drawn")
for n, a, b in zip(names, t, t[1:]):
    print(f"{b - a:.4f} {n}")
"""


def stages_s(tree: Path = HERE) -> dict[str, float]:
    """CPU seconds of each part of the command (:data:`_STAGES_CODE`), and of an interpreter
    that does nothing, in fresh interpreters from ``tree``."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    before = _children_cpu_s()
    subprocess.run([sys.executable, "-c", "pass"], cwd=tree, env=env, check=True)
    parts = {"interpreter start and exit": _children_cpu_s() - before}
    out = subprocess.run([sys.executable, "-c", _STAGES_CODE], cwd=tree, env=env, check=True,
                         capture_output=True, text=True).stdout
    for line in out.splitlines():
        seconds, name = line.split(" ", 1)
        parts[name] = float(seconds)
    return parts


def offline_rtf(duration_s: float | None = None) -> tuple[float, float, int]:
    """(sim seconds, wall seconds, samples) of the offline rectangle run (kernels warmed first)."""
    sc = load_scenario("rectangle_fault_free")
    run(sc.replace(duration_s=0.1))  # compile or load the kernels outside the timing
    if duration_s is not None:
        sc = sc.replace(duration_s=duration_s)
    t0 = time.perf_counter()
    tr = run(sc)
    return sc.duration_s, time.perf_counter() - t0, len(tr.time_s)


def _measure_in(tree: Path, what: str, n: int) -> float:
    """One measurement in a fresh interpreter with ``tree`` first on the path."""
    if what.startswith("command"):
        wall, cpu = command_s(tree, plots=what == "command")
        _COMMAND_CPU_S.setdefault((tree, what), []).append(cpu)
        return OFFLINE_S / wall
    code = ("import sys; from tools.bench_sitl import step_cost_us, offline_rtf\n"
            f"w = {what!r}\n"
            "if w == 'offline':\n"
            f"    d, wall, _ = offline_rtf({n / 1000.0!r})\n    print(d / wall)\n"
            "else:\n"
            f"    name, integ = w.split(':'); print(step_cost_us(name, integ, {n}, 3))\n")
    env = dict(os.environ, PYTHONPATH=str(tree))
    out = subprocess.run([sys.executable, "-c", code], cwd=tree, env=env, check=True,
                         capture_output=True, text=True).stdout
    return float(out.strip().splitlines()[-1])


#: the rectangle's duration [s]; the offline and whole-command figures fly all of it
OFFLINE_S = 300.0
#: CPU seconds of each whole-command measurement, by (tree, case), for the A/B's report
_COMMAND_CPU_S: dict[tuple[Path, str], list[float]] = {}
#: real-time factors (higher is better) rather than µs per step
_RTF_CASES = ("offline", "command-no-plots", "command")
_RTF_LABELS = {"offline": "offline 300 s, in-process", "command-no-plots": "python -m sitl run --no-plots",
               "command": "python -m sitl run (plots)"}


#: every row of the A/B, in its order
AB_CASES = (*(f"{name}:{integ}" for name, integ in STEP_CASES), *_RTF_CASES)


def ab(baseline: Path, n: int, rounds: int, cases: Sequence[str] = AB_CASES) -> None:
    print(f"A/B: baseline {baseline} vs current {HERE}, {rounds} alternating rounds, best of each")
    for what in cases:
        rtf = what in _RTF_CASES
        worst = 0.0 if rtf else float("inf")
        best = {"baseline": worst, "current": worst}
        for _ in range(rounds):
            for label, tree in (("baseline", baseline), ("current", HERE)):
                v = _measure_in(tree, what, n if not rtf else round(OFFLINE_S * 1000))
                best[label] = max(best[label], v) if rtf else min(best[label], v)
        b, c = best["baseline"], best["current"]
        if rtf:
            cpu = ""
            if what.startswith("command"):
                cb, cc = (min(_COMMAND_CPU_S[(tree, what)]) for tree in (baseline, HERE))
                cpu = f"; CPU {cb:.2f} s -> {cc:.2f} s (ratio {cc / cb:.2f})"
            print(f"{_RTF_LABELS[what]:30s} baseline {b:7.1f}x  current {c:7.1f}x real time  "
                  f"speed ratio {c / b:.2f}  ({OFFLINE_S / b:.2f} s -> {OFFLINE_S / c:.2f} s wall{cpu})",
                  flush=True)
        else:
            print(f"{what:30s} baseline {b:6.2f} µs  current {c:6.2f} µs  ratio {c / b:.2f}", flush=True)


def breakdown(trees: dict[str, Path], rounds: int) -> None:
    """The parts of the command (:func:`stages_s`) per tree, alternating, best of ``rounds``."""
    best: dict[str, dict[str, float]] = {label: {} for label in trees}
    for _ in range(rounds):
        for label, tree in trees.items():
            for part, seconds in stages_s(tree).items():
                best[label][part] = min(best[label].get(part, float("inf")), seconds)
    labels = list(trees)
    print("parts of python -m sitl run, one after another in one process, CPU s (best of "
          f"{rounds}): " + " | ".join(labels))
    for part in best[labels[0]]:
        row = "  ".join(f"{best[label].get(part, float('nan')):6.3f} s" for label in labels)
        print(f"  {part:30s} {row}")
    for label in labels:
        print(f"  {'sum (' + label + ')':30s} {sum(best[label].values()):6.3f} s")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="fewer steps (for CI smoke runs)")
    ap.add_argument("--baseline", type=Path, default=None, help="another checkout to compare against")
    ap.add_argument("--rounds", type=int, default=3, help="alternating rounds of the A/B (default 3)")
    ap.add_argument("--cases", nargs="+", choices=AB_CASES, default=AB_CASES, metavar="CASE",
                    help=f"rows of the A/B (default all: {' '.join(AB_CASES)})")
    ap.add_argument("--breakdown", action="store_true",
                    help="time each part of the command (imports, kernels, run, trace, plots) in "
                         "turn, for this tree and the baseline")
    args = ap.parse_args(argv)
    n = 10_000 if args.quick else 50_000
    if args.breakdown:
        trees = {"current": HERE} if args.baseline is None else {"baseline": args.baseline.resolve(),
                                                                  "current": HERE}
        breakdown(trees, args.rounds)
        return 0
    if args.baseline is not None:
        ab(args.baseline.resolve(), n, args.rounds, args.cases)
        return 0
    for name, integ in STEP_CASES:
        label = f"{name}{' (fault on)' if load_scenario(name).faults else ''}"
        print(f"{label:33s} {integ}: {step_cost_us(name, integ, n):6.2f} µs per physics+control step "
              "(1 kHz physics, 500 Hz control; best of 5; target <= 15)")
    d, wall, samples = offline_rtf(30.0 if args.quick else None)
    print(f"rectangle_fault_free offline, in-process: {d:g} s in {wall:.3f} s wall = {d / wall:.0f}x real "
          f"time (target >= 1,000x), {samples} samples recorded; "
          f"{wall / (d * load_scenario('rectangle_fault_free').rates.physics_hz) * 1e9:.0f} ns per tick")
    if not args.quick:
        for plots in (False, True):
            wall, cpu = command_s(plots=plots)
            print(f"python -m sitl run rectangle_fault_free{'' if plots else ' --no-plots'}: {wall:.2f} s = "
                  f"{OFFLINE_S / wall:.0f}x real time, {cpu:.2f} CPU s (target >= 300x with plots)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
