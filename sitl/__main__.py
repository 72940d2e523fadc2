"""``python -m sitl``: command-line entry of the simulated autopilot.

Owns: argument parsing and file output for the subcommands. ``run`` runs a scenario offline
and writes the trace and plots; ``serve`` (the MAVLink endpoint) is added by ``sitl/serve.py``
when that module exists, through its ``add_parser(subparsers)`` function.
Must not touch: simulation logic (it calls :mod:`sitl.offline`).
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import importlib
import importlib.util
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

from companion.model.config import ConfigError

if TYPE_CHECKING:
    from sitl.plot_worker import PlotJob


def cmd_run(args: argparse.Namespace) -> int:
    # numpy before the plot worker is forked: both processes need it, and the child inherits it
    # instead of importing it again (~0.07 CPU s); it survives the fork (OpenBLAS's fork
    # handlers stop and restart its threads)
    import numpy  # noqa: F401

    from sitl.plot_worker import PlotJob

    # started first: where a second core is free, matplotlib is imported and the figures drawn
    # beside the kernels' loading, the run and the trace's writing (sitl/plot_worker.py)
    with contextlib.nullcontext() if args.no_plots else PlotJob(args.out) as plots:
        return _run(args, plots)


def _run(args: argparse.Namespace, plots: PlotJob | None) -> int:
    from sitl.offline import run
    from sitl.scenario import load_scenario

    try:
        scenario = load_scenario(args.scenario)
    except ConfigError as exc:
        print(f"sitl run: bad scenario {args.scenario}: {exc}", file=sys.stderr)
        return 2
    if args.seed is not None:
        scenario = scenario.replace(seed=args.seed)
    if args.duration is not None:
        scenario = scenario.replace(duration_s=args.duration)
    t0 = time.perf_counter()
    trace = run(scenario)
    wall = time.perf_counter() - t0
    if plots is not None:
        plots.submit(trace)
    out = Path(args.out)
    path = trace.save(out)
    print(f"{scenario.name}: {scenario.duration_s:g} s simulated in {wall:.2f} s "
          f"({scenario.duration_s / wall:.0f}x real time)")
    for e in trace.events:
        print(f"  {e.time_s:9.3f} s  {e.kind:12s} {e.detail}")
    print(f"trace: {path}")
    if plots is not None:
        for p in plots.paths():
            print(f"plot:  {p}")
    return 0


def build_parser(subcommands: frozenset[str] | None = None) -> argparse.ArgumentParser:
    """The command line; with ``subcommands``, only those added (a ``run`` does not import the
    endpoint's module, ~20 ms of start-up)."""
    parser = argparse.ArgumentParser(prog="python -m sitl", description="mavftc simulated autopilot")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("run", help="run a scenario offline as fast as possible; write trace and plots")
    p.add_argument("scenario", help="scenario TOML path or shipped name (see sitl/scenarios/)")
    p.add_argument("--out", required=True, help="output directory (trace.npz, events.csv, *.png)")
    p.add_argument("--seed", type=int, default=None, help="override the scenario's seed")
    p.add_argument("--duration", type=float, default=None, help="override duration_s")
    p.add_argument("--no-plots", action="store_true", help="write the trace only")
    p.set_defaults(func=cmd_run)
    if (subcommands is None or "serve" in subcommands) and importlib.util.find_spec("sitl.serve") is not None:
        serve = importlib.import_module("sitl.serve")
        serve.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """The process's entry (``python -m sitl``, ``mavftc-sitl``)."""
    given = sys.argv[1:] if argv is None else argv
    only_run = frozenset({"run"}) if given[:1] == ["run"] else None
    if only_run:
        # A run is one bounded job: its imports (numpy, numba's registries, ~110,000 objects)
        # set off ~250 collections that find ~1,200 objects of garbage in all (~0.1 CPU s), and
        # the run makes arrays and closed files, freed by reference counting. The plot workers
        # turn the collector back on once they have imported matplotlib (sitl/plot_worker.py).
        gc.disable()
    args = build_parser(only_run).parse_args(given)
    code = int(args.func(args))
    # The interpreter's shutdown runs full collections over every object left (~0.2–0.4 CPU s
    # after a run); frozen (in the permanent generation) they are not traversed.
    gc.freeze()
    return code


if __name__ == "__main__":
    raise SystemExit(main())
