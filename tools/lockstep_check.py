"""Whether a pair's result depends on the machine's speed: a scenario flown with and without the
SITL's lockstep with the companion (``sitl serve --lockstep-companion MS``).

Owns: nothing but the comparison. Each run is :func:`tools.pair.run_pair` with the SITL given
``--lockstep-companion MS`` (or not) and the companion given ``--status-rate HZ``: its FTC_STATUS
carries the autopilot time of the newest sample it used, and must come at least once per MS of
sim time for the lockstep not to hold the SITL for nothing (HZ ≥ speedup × 1000 / MS; the default
is twice that). Printed per run: the companion's largest lag behind the SITL when its messages
arrived (sim ms), the SITL's holds and real-time factor, the decisions (severity timeline), the
touchdown speed and whether it crashed.

    python -m tools.lockstep_check [SCENARIO] --out DIR [--speedup 20] [--ms 200] [--duration S]
                                   [--modes off on] [--json]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from tools.pair import PairConfig, read_pair, run_pair, summarize

#: the companion reports its progress this many times per MS of sim time (at the default rate)
REPORTS_PER_ALLOWANCE = 2
MS_PER_S = 1000.0


def status_rate_hz(speedup: float, ms: int) -> float:
    """The companion's FTC_STATUS rate [Hz wall] that reports its progress REPORTS_PER_ALLOWANCE
    times per ``ms`` of sim time at ``speedup``."""
    return REPORTS_PER_ALLOWANCE * max(speedup, 1.0) * MS_PER_S / ms


def _sitl_summary(out: Path) -> dict[str, str]:
    lines = (out / "sitl.stdout.log").read_text().splitlines()
    done = next((ln for ln in reversed(lines) if "done:" in ln), "")
    pairs = (item.strip().split(" ", 1) for item in done.split("done:", 1)[-1].split(",") if item.strip())
    return {k: v for k, v in (p for p in pairs if len(p) == 2)}


def fly(scenario: str, out: Path, speedup: float, ms: int | None, status_hz: float,
        duration_s: float | None) -> dict[str, Any]:
    sitl_args = ("--lockstep-companion", str(ms)) if ms is not None else ()
    run = run_pair(PairConfig(scenario, out, speedup=speedup, duration_s=duration_s, sitl_args=sitl_args,
                              companion_args=("--status-rate", f"{status_hz:g}")))
    s = summarize(read_pair(out), run.scenario_path)
    sitl = _sitl_summary(out)
    touchdown = s.parking.touchdown if s.parking is not None else None
    return {
        "speedup": speedup, "lockstep_ms": ms, "ok": run.ok, "crashed": s.crashed,
        "touchdown_m_s": round(touchdown.speed_m_s, 3) if touchdown is not None else None,
        "severity": [f"{x.value}@{x.t_s:.2f}" for x in s.severity],
        "companion_lag_max_ms": int(float(sitl.get("companion_lag_max_ms", "nan"))),
        "lockstep_holds": int(float(sitl.get("lockstep_holds", "0"))),
        "realtime_factor": float(sitl.get("realtime_factor", "nan")), "out": str(out),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.lockstep_check", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scenario", nargs="?", default="rectangle_fatal")
    ap.add_argument("--out", type=Path, required=True, help="a directory per run is made in it")
    ap.add_argument("--speedup", type=float, default=20.0)
    ap.add_argument("--ms", type=int, default=200, help="the lockstep allowance [ms sim time]")
    ap.add_argument("--status-rate", type=float, default=None,
                    help="the companion's FTC_STATUS rate [Hz wall] (default: see above)")
    ap.add_argument("--duration", type=float, default=175.0, help="sim seconds (default 175)")
    ap.add_argument("--modes", nargs="+", choices=("off", "on"), default=["off", "on"])
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    hz = args.status_rate if args.status_rate is not None else status_rate_hz(args.speedup, args.ms)
    rows = []
    for mode in args.modes:
        ms = args.ms if mode == "on" else None
        out = args.out / f"x{args.speedup:g}_lockstep_{mode}"
        rows.append(fly(args.scenario, out, args.speedup, ms, hz, args.duration))
        r = rows[-1]
        if not args.json:
            lock = f"lockstep {ms} ms" if ms is not None else "no lockstep"
            td = f"{r['touchdown_m_s']:.3f} m/s" if r["touchdown_m_s"] is not None else "none"
            print(f"{args.scenario} x{args.speedup:g}, {lock:16s}: crash {r['crashed']}, touchdown {td}, "
                  f"companion lag max {r['companion_lag_max_ms']} ms, holds {r['lockstep_holds']}, "
                  f"{r['realtime_factor']:.1f}x real time; severity {' '.join(r['severity'])}", flush=True)
    if args.json:
        print(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
