"""``make demo``: the headline experiment over UDP — §5.2's rectangle with the fatal thrust fault.

The SITL (``python -m sitl serve``) and the companion (``python -m companion``) run as two
processes joined by MAVLink on 127.0.0.1 (an ephemeral port), through :mod:`tools.pair`. The
companion detects the fault (~130.3 s), rates it PFTA → AFTA (compensation streamed) → PARKING,
holds, lands at 0.5 m/s and disarms on touchdown. The demo flies the first 180 s of the 300 s
scenario (touchdown is at ~165 s; nothing happens after it) at speedup 20, then writes
``out/demo/report.md`` with the metrics, Figs. 21–24 and the paper's §5.2 numbers beside ours.

Owns: choosing that run and printing where its report is. Must not touch: the pair runner, the
metrics or the figures (it only calls them). Exit code 0 when the parking succeeded (PARKING,
touchdown ≤ 0.6 m/s, motors off, no crash), 1 otherwise.
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from pathlib import Path

from tools.pair import (
    DEFAULT_SPEEDUP,
    PairConfig,
    Strategy,
    md_cell,
    read_pair,
    run_pair,
    summarize,
    write_pair_report,
)
from tools.reproduce import TOUCHDOWN_SPEED_MAX_M_S, fatal_section

SCENARIO = "rectangle_fatal"
DURATION_S = 180.0


def _raise_interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.demo", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("out/demo"), help="output directory (default out/demo)")
    ap.add_argument("--speedup", type=float, default=DEFAULT_SPEEDUP,
                    help=f"sim seconds per wall second (default {DEFAULT_SPEEDUP:g})")
    ap.add_argument("--duration", type=float, default=DURATION_S,
                    help=f"sim seconds (default {DURATION_S:g})")
    args = ap.parse_args(argv)
    signal.signal(signal.SIGTERM, _raise_interrupt)
    t0 = time.perf_counter()
    print(f"demo: {SCENARIO} over UDP (SITL + companion), {args.duration:g} s of sim time at speedup "
          f"{args.speedup:g} ...", flush=True)
    cfg = PairConfig(SCENARIO, args.out, speedup=args.speedup, strategy=Strategy.AUTO,
                     duration_s=args.duration)
    try:
        run = run_pair(cfg)
    except KeyboardInterrupt:
        print(f"demo: interrupted; both processes stopped; partial records in {args.out}", file=sys.stderr)
        return 130
    report = write_pair_report(run)
    if run.error is not None:
        print(f"demo: FAILED: {run.error}\ndemo: partial records and report: {report}", file=sys.stderr)
        return 1
    data = read_pair(args.out)
    summary = summarize(data, run.scenario_path)
    rows, figs = fatal_section(data, summary, run.scenario_path, args.out, {21, 22, 23, 24})
    lines = ["", "## §5.2 fault parking beside the paper", "", "| result | the paper | ours | note |",
             "|---|---|---|---|"]
    lines += ["| " + " | ".join(md_cell(x) for x in row) + " |" for row in rows]
    lines += ["", f"The demo flies {args.duration:g} s of the 300 s scenario (touchdown is at ~165 s).", ""]
    lines += [f"![{p.stem}]({p.name})" for p in figs]
    with report.open("a") as fh:
        fh.write("\n".join(lines) + "\n")
    p = summary.parking
    timeline = [(step.t_s, f"severity {step.value} ({step.detail})") for step in summary.severity]
    if p is not None:
        for t, what in ((p.hover_s, "hover"), (p.land_s, "land"), (p.disarm_s, "disarm")):
            if t is not None:
                timeline.append((t, f"parking: {what}"))
        if p.touchdown is not None:
            timeline.append((p.touchdown.t_s, f"touchdown at {p.touchdown.speed_m_s:.2f} m/s"))
    for t, what in sorted(timeline, key=lambda row: row[0]):  # one timeline, in sim time
        print(f"  {t:7.2f} s  {what}")
    ok = (p is not None and p.touchdown is not None and p.touchdown.speed_m_s <= TOUCHDOWN_SPEED_MAX_M_S
          and summary.armed_at_end is False and not summary.crashed)
    verdict = "parked safely" if ok else "PARKING DID NOT SUCCEED"
    print(f"demo: {verdict}; {time.perf_counter() - t0:.0f} s wall")
    print(f"demo: report: {report}")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
