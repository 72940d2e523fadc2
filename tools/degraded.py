"""``python -m tools.degraded``: issue 12 §4's figures, the pair flown over a degraded link.

Owns: choosing the runs (which scenario, strategy, where the outage falls), flying each through
:func:`tools.pair.run_pair` on a clean link and through :mod:`tools.chaos`'s proxy, and printing
the figures against their targets (as a table, and as JSON with ``--json``). Must not touch: the
pair runner, the processes, the proxy or the metrics (it only calls them).

The cases (the link SPEC, default :data:`DEFAULT_SPEC`, plus one outage of ``--outage-s`` placed
per case; every duration is sim time, see ``tools.pair --chaos``):

- ``scenario1``: ``scenario1_f1`` (eq. 44's 1/5 Hz thrust fault from 75 s) monitored
  (``--strategy none``), outage at 100 s: thrust-estimate RMSE degraded / clean ≤ 2.
- ``fatal``: ``rectangle_fatal`` (§5.2's fatal fault) flown by the companion as shipped, first
  180 s, outage at 145 s (while it parks): RMSE ratio ≤ 2, PARKING reached, touchdown ≤ 0.6 m/s,
  disarmed, no crash.
- ``serious``: ``rectangle_serious`` as shipped, outage at 120 s (during the compensation):
  compensation (AFTC) commanded and no crash.
- ``free``: ``--free-flights`` fault-free flights (``rectangle_fault_free`` with §5.1.3's altitude
  noise P = 1e-4 at Ts = 0.01 s, the shipped noisy-flight bounds, seeds 1..N), ``--free-duration``
  s each, outage at half the flight: no severity above NA in any.

Usage::

    python -m tools.degraded [--out DIR] [--speedup X] [--spec SPEC] [--outage-s S]
                             [--cases scenario1,fatal,serious,free] [--free-flights N]
                             [--free-duration S] [--json FILE]

Exit code 0 when every target checked holds, 1 when one does not (the table says which), 2 for
bad arguments.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from tools.chaos import ChaosSpec, ChaosSpecError
from tools.pair import (
    DEFAULT_SPEEDUP,
    PairConfig,
    PairConfigError,
    PairSummary,
    Strategy,
    read_pair,
    run_pair,
    summarize,
)
from tools.pair_inputs import write_toml_copy

#: §4's link: 10 % loss, 20 ms ± 50 ms delay (jitter reorders), 2 % duplication
DEFAULT_SPEC = "loss=0.1,delay=20ms,jitter=50ms,dup=0.02,seed=1"
#: §4's one outage [sim s]
DEFAULT_OUTAGE_S = 3.0
#: the targets
RMSE_RATIO_MAX = 2.0
TOUCHDOWN_SPEED_MAX_M_S = 0.6
#: the fatal case flies the scenario's first 180 s (touchdown is at ~165 s), as the demo does
FATAL_DURATION_S = 180.0
#: where each case's outage starts [sim s] (see the module docstring)
OUTAGE_AT_S = {"scenario1": 100.0, "fatal": 145.0, "serious": 120.0}
#: the fault-free flights: §5.2's rectangle with §5.1.3's altitude-sensor noise
FREE_SCENARIO = "rectangle_fault_free"
FREE_NOISE = {"sample_time_s": 0.01, "pos_power": [0.0, 0.0, 1e-4]}
FREE_BOUNDS = "pelican_noisy"
DEFAULT_FREE_FLIGHTS = 10
DEFAULT_FREE_DURATION_S = 300.0
CASES = ("scenario1", "fatal", "serious", "free")
#: what the JSON keeps of each run's pair.json
RUN_KEYS = ("scenario", "chaos", "chaos_applied", "chaos_stats", "wall_s")


class DegradedError(RuntimeError):
    """A pair run of the figures failed (a process crashed or hung); names the run."""


@dataclass
class Figure:
    """One figure: what was measured, the target, and whether it holds."""

    case: str
    what: str
    value: str
    target: str
    holds: bool


@dataclass
class Figures:
    spec: str
    outage_s: float
    speedup: float
    rows: list[Figure] = field(default_factory=list)
    runs: dict[str, dict[str, Any]] = field(default_factory=dict)

    @property
    def all_hold(self) -> bool:
        return all(r.holds for r in self.rows)

    def add(self, case: str, what: str, value: str, target: str, holds: bool) -> None:
        self.rows.append(Figure(case, what, value, target, holds))

    def table(self) -> str:
        lines = ["| case | figure | value | target | holds |", "|---|---|---|---|---|"]
        lines += [f"| {r.case} | {r.what} | {r.value} | {r.target} | {'yes' if r.holds else 'NO'} |"
                  for r in self.rows]
        return "\n".join(lines)


def degraded_spec(spec: str, outage_at_s: float, outage_s: float) -> str:
    """``spec`` with one outage of ``outage_s`` from ``outage_at_s`` (sim seconds)."""
    text = f"{spec},outage={outage_at_s:g}s+{outage_s:g}s" if outage_s > 0 else spec
    ChaosSpec.parse(text)  # a bad SPEC is refused before anything flies
    return text


def fly(cfg: PairConfig) -> tuple[PairSummary, dict[str, Any]]:
    """One pair run into ``cfg.out``; its summary and what pair.json recorded."""
    run = run_pair(cfg)
    if run.error is not None:
        raise DegradedError(f"{cfg.out.name}: {run.error}")
    summary = summarize(read_pair(cfg.out, cfg.vehicle), run.scenario_path)
    return summary, run.to_json()


def _used(s: PairSummary) -> str:
    """Samples the companion used, and its drop counters (messages, not samples: one sample is
    assembled from several messages)."""
    counts = ", ".join(f"{k} {n}" for k, n in s.dropped.items() if n)
    return f"{s.samples} ({counts or 'no drops'})"


def _rmse_ratio(fig: Figures, case: str, clean: PairSummary, bad: PairSummary) -> None:
    if clean.thrust_estimate is None or bad.thrust_estimate is None:
        fig.add(case, "f̂_T RMSE degraded / clean", "not scored", f"≤ {RMSE_RATIO_MAX:g}×", False)
        return
    c, d = clean.thrust_estimate.rmse, bad.thrust_estimate.rmse
    ratio = d / c if c > 0 else float("inf")
    fig.add(case, "f̂_T RMSE degraded / clean", f"{d:.4g} / {c:.4g} N = {ratio:.2f}×",
            f"≤ {RMSE_RATIO_MAX:g}×", ratio <= RMSE_RATIO_MAX)
    fig.add(case, "samples used by the companion: clean; degraded", f"{_used(clean)}; {_used(bad)}",
            "(reported)", True)


def _parking(fig: Figures, case: str, s: PairSummary) -> None:
    p = s.parking
    speed = None if p is None or p.touchdown is None else p.touchdown.speed_m_s
    reached = bool(s.severity) and s.severity[-1].value == "PARKING"
    fig.add(case, "PARKING reached", "yes" if reached else "no", "yes", reached)
    fig.add(case, "touchdown speed", "–" if speed is None else f"{speed:.2f} m/s",
            f"≤ {TOUCHDOWN_SPEED_MAX_M_S:g} m/s",
            speed is not None and 0.0 < speed <= TOUCHDOWN_SPEED_MAX_M_S)
    fig.add(case, "disarmed at the end, no crash", f"{s.armed_at_end is False}, crash {s.crashed}",
            "True, crash False", s.armed_at_end is False and not s.crashed)


def run_figures(out: Path, cases: tuple[str, ...], spec: str, outage_s: float, speedup: float,
                free_flights: int, free_duration_s: float) -> Figures:
    fig = Figures(spec, outage_s, speedup)

    def record(name: str, info: dict[str, Any]) -> None:
        fig.runs[name] = {k: info.get(k) for k in RUN_KEYS}

    if "scenario1" in cases:
        chaos = degraded_spec(spec, OUTAGE_AT_S["scenario1"], outage_s)
        clean, ci = fly(PairConfig(
            "scenario1_f1", out / "scenario1_clean", speedup=speedup, strategy=Strategy.NONE))
        bad, bi = fly(PairConfig(
            "scenario1_f1", out / "scenario1_degraded", speedup=speedup, strategy=Strategy.NONE, chaos=chaos))
        record("scenario1_clean", ci)
        record("scenario1_degraded", bi)
        _rmse_ratio(fig, "scenario1", clean, bad)
    if "fatal" in cases:
        chaos = degraded_spec(spec, OUTAGE_AT_S["fatal"], outage_s)
        clean, ci = fly(PairConfig(
            "rectangle_fatal", out / "fatal_clean", speedup=speedup, duration_s=FATAL_DURATION_S))
        bad, bi = fly(PairConfig(
            "rectangle_fatal", out / "fatal_degraded", speedup=speedup, duration_s=FATAL_DURATION_S,
            chaos=chaos))
        record("fatal_clean", ci)
        record("fatal_degraded", bi)
        _rmse_ratio(fig, "fatal", clean, bad)
        _parking(fig, "fatal (degraded)", bad)
    if "serious" in cases:
        chaos = degraded_spec(spec, OUTAGE_AT_S["serious"], outage_s)
        bad, bi = fly(PairConfig(
            "rectangle_serious", out / "serious_degraded", speedup=speedup, chaos=chaos))
        record("serious_degraded", bi)
        compensated = any(x.value == "AFTC" for x in bad.strategy)
        fig.add("serious (degraded)", "compensation (AFTC) commanded",
                ", ".join(f"{x.value}@{x.t_s:.1f}s" for x in bad.strategy) or "none", "AFTC", compensated)
        fig.add("serious (degraded)", "crash", "yes" if bad.crashed else "no", "no", not bad.crashed)
    if "free" in cases and free_flights > 0:
        from companion.bounds import BOUNDS_DIR
        from sitl.scenario import resolve_path

        above = []
        chaos = degraded_spec(spec, free_duration_s / 2.0, outage_s)
        for seed in range(1, free_flights + 1):
            name = f"free_seed{seed}"
            (out / name).mkdir(parents=True, exist_ok=True)
            noisy = out / name / f"{FREE_SCENARIO}_noisy.toml"
            scenario = write_toml_copy(resolve_path(FREE_SCENARIO), noisy,
                                       {("noise",): FREE_NOISE, ("seed",): seed})
            s, info = fly(PairConfig(str(scenario), out / name, speedup=speedup, duration_s=free_duration_s,
                                     bounds=BOUNDS_DIR / f"{FREE_BOUNDS}.toml", chaos=chaos))
            record(name, info)
            above.append(sum(1 for x in s.severity if x.value != "NA"))
        fig.add("free (degraded)", f"severity changes above NA in {free_flights} × {free_duration_s:g} s",
                f"{sum(above)} (per flight {above})", "0", sum(above) == 0)
    return fig


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.degraded", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("out/degraded"),
                    help="run directories (default out/degraded)")
    ap.add_argument("--speedup", type=float, default=DEFAULT_SPEEDUP,
                    help=f"sim seconds per wall second (default {DEFAULT_SPEEDUP:g})")
    ap.add_argument("--spec", default=DEFAULT_SPEC, help=f"the link's impairment (default {DEFAULT_SPEC})")
    ap.add_argument("--outage-s", type=float, default=DEFAULT_OUTAGE_S,
                    help=f"the one outage's length in sim s (default {DEFAULT_OUTAGE_S:g}; 0: none)")
    ap.add_argument("--cases", default=",".join(CASES), help=f"comma-separated subset of {', '.join(CASES)}")
    ap.add_argument("--free-flights", type=int, default=DEFAULT_FREE_FLIGHTS,
                    help=f"fault-free flights (default {DEFAULT_FREE_FLIGHTS})")
    ap.add_argument("--free-duration", type=float, default=DEFAULT_FREE_DURATION_S,
                    help=f"sim s per fault-free flight (default {DEFAULT_FREE_DURATION_S:g})")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures here")
    args = ap.parse_args(argv)
    cases = tuple(c.strip() for c in args.cases.split(",") if c.strip())
    unknown = [c for c in cases if c not in CASES]
    if unknown:
        ap.error(f"--cases: unknown {', '.join(unknown)} (one of {', '.join(CASES)})")
    if args.speedup <= 0 or args.outage_s < 0 or args.free_duration <= 0:
        ap.error("--speedup and --free-duration must be > 0, --outage-s >= 0")
    try:
        fig = run_figures(args.out, cases, args.spec, args.outage_s, args.speedup, args.free_flights,
                          args.free_duration)
    except (ChaosSpecError, PairConfigError) as e:
        print(f"tools.degraded: {e}", file=sys.stderr)
        return 2
    except DegradedError as e:
        print(f"tools.degraded: FAILED: {e}", file=sys.stderr)
        return 1
    print(f"degraded link: {fig.spec} + one {fig.outage_s:g} s outage (sim time), speedup {fig.speedup:g}")
    print(fig.table())
    if args.json is not None:
        doc = {"spec": fig.spec, "outage_s": fig.outage_s, "speedup": fig.speedup,
               "figures": [asdict(r) for r in fig.rows], "runs": fig.runs}
        args.json.write_text(json.dumps(doc, indent=2))
    return 0 if fig.all_hold else 1


if __name__ == "__main__":
    raise SystemExit(main())
