"""``make demo``: the offline paper runs, printing where their traces and plots are.

Owns: choosing and running the demo scenarios (for now offline; the lead will switch this to the
UDP SITL/companion pair). Output goes under ``out/demo/`` (git-ignored) unless --out is given.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from sitl.offline import run
from sitl.plots import write_plots
from sitl.scenario import load_scenario

DEMO_SCENARIOS = ("rectangle_fault_free", "scenario1_f2")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default="out/demo", help="output directory (default out/demo)")
    args = ap.parse_args(argv)
    root = Path(args.out)
    for name in DEMO_SCENARIOS:
        sc = load_scenario(name)
        t0 = time.perf_counter()
        tr = run(sc)
        wall = time.perf_counter() - t0
        d = root / name
        tr.save(d)
        plots = write_plots(tr, d)
        print(f"{name}: {sc.description}")
        print(f"  {sc.duration_s:g} s simulated in {wall:.1f} s; events: "
              f"{', '.join(f'{e.kind}@{e.time_s:.1f}s' for e in tr.events) or 'none'}")
        print(f"  trace: {d / 'trace.npz'}")
        print(f"  plots: {', '.join(str(p) for p in plots)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
