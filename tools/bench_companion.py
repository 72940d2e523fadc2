"""Per-sample cost of the companion's decision path: observers → classifier → supervisor.

Prints p50/p99 µs per sample for ``FtcCore.step`` (and the observer bank alone) on synthetic
samples at 250 Hz: a hovering vehicle with a slow attitude wobble and, from half-way, a 2 N
thrust sine (so detection, estimation, isolation and compensation all run). Decoding MAVLink
is the link's and is measured there. Usage: ``python -m tools.bench_companion [--samples N]
[--baseline DIR]``.

``--baseline DIR``: an A/B in one process. DIR holds an older ``companion/model/mixer.py``,
``observers.py``, ``severity.py``, ``supervisor.py`` and ``bounds/`` (e.g. a ``git worktree`` of
an older commit); they are
loaded beside the working tree's and both are fed the same samples in alternating chunks of 250,
so load from other processes on a shared machine hits both alike; the ratios are what to read.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path
from types import ModuleType

from companion.bounds import load_bounds
from companion.model.vehicle import load_profile
from companion.observers import ObserverBank
from companion.samples import Sample
from companion.supervisor import FtcCore
from tools.bench_companion_link import installed, load_baseline


def synthetic_samples(n: int, rate_hz: float = 250.0) -> list[Sample]:
    profile = load_profile("pelican")
    mixer = profile.mixer()
    h = profile.hover_omega_sq_rad2_s2
    out = []
    for k in range(n):
        t = k / rate_hz
        f = 2.0 * math.sin(2 * math.pi * t / 5.0) if k > n // 2 else 0.0
        dw = -f / (4 * profile.thrust_coeff_n_s2)
        wob = 0.02 * math.sin(2 * math.pi * 0.5 * t)
        w = (h + dw + 50 * wob, h + dw, h + dw - 50 * wob, h + dw)
        out.append(Sample.from_outputs(int(t * 1000), (0.0, 0.0, 10.0 + 0.01 * math.sin(t)), (0.0, 0.0, 0.01),
                                       (wob, -wob, 0.1), (0.1 * wob, 0.0, 0.0), w, mixer, on_ground=False,
                                       armed=True))
    return out


def percentiles(ns: list[int]) -> tuple[float, float]:
    s = sorted(ns)
    return s[len(s) // 2] / 1e3, s[min(len(s) - 1, int(len(s) * 0.99))] / 1e3


def _load_baseline(directory: Path) -> dict[str, ModuleType]:
    """The baseline's mixer/observers/severity/supervisor/bounds modules, imported against each other."""
    return load_baseline(directory, ("mixer", "observers", "severity", "supervisor", "bounds"))


def ab(samples: list[Sample], baseline: Path) -> None:
    profile = load_profile("pelican")
    st = load_bounds("pelican", profile)
    base = _load_baseline(baseline)
    with installed(base):  # the baseline's own config classes and enums
        base_st = base["bounds"].load_bounds("pelican", profile)
        base_bank = base["observers"].ObserverBank(profile, base_st.observer, base_st.detection,
                                                   base_st.isolation)
        base_core = base["supervisor"].FtcCore(profile, base_st)
    steps = {
        ("baseline", "observers"): base_bank.step,
        ("baseline", "core"): base_core.step,
        ("current", "observers"): ObserverBank(profile, st.observer, st.detection, st.isolation).step,
        ("current", "core"): FtcCore(profile, st).step,
    }
    ns: dict[tuple[str, str], list[int]] = {k: [] for k in steps}
    clock = time.perf_counter_ns
    for c in range(0, len(samples), 250):
        chunk = samples[c:c + 250]
        for key, fn in steps.items():
            out = ns[key]
            for s in chunk:
                t0 = clock()
                fn(s)
                out.append(clock() - t0)
    for what in ("observers", "core"):
        b50, b99 = percentiles(ns[("baseline", what)][100:])
        c50, c99 = percentiles(ns[("current", what)][100:])
        print(f"{what:10s} p50 baseline {b50:6.1f} µs  current {c50:6.1f} µs  ratio {c50 / b50:.2f}   "
              f"p99 {b99:7.1f} / {c99:7.1f} µs")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=20000)
    ap.add_argument("--baseline", type=Path, default=None,
                    help="directory with an older companion/{observers,severity,supervisor}.py: A/B")
    args = ap.parse_args()
    if args.baseline is not None:
        ab(synthetic_samples(args.samples), args.baseline)
        return
    profile = load_profile("pelican")
    samples = synthetic_samples(args.samples)
    core = FtcCore(profile, load_bounds("pelican", profile))
    bank = ObserverBank(profile)
    for name, fn in (("observers", bank.step), ("core (observers+severity+supervisor)", core.step)):
        ns = []
        clock = time.perf_counter_ns
        cpu0 = time.process_time_ns()
        for s in samples:
            t0 = clock()
            fn(s)
            ns.append(clock() - t0)
        # CPU time per sample as well: on a shared machine wall-clock percentiles include the
        # time other processes held the core.
        cpu_us = (time.process_time_ns() - cpu0) / len(samples) / 1e3
        p50, p99 = percentiles(ns[100:])
        print(f"{name:40s} p50 {p50:7.1f} µs   p99 {p99:7.1f} µs   mean CPU {cpu_us:6.1f} µs"
              f"   ({len(ns)} samples)")


if __name__ == "__main__":
    main()
