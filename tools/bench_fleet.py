"""``python -m tools.bench_fleet``: the largest fleet this machine flies at real time with 0 drops.

Owns: the search over N (doubling from ``--start`` until a fleet fails to hold real time or
``--max`` is reached, then bisecting between the last N that held and the first that did not),
and its table (one row per fleet flown: samples, drops, deadline misses, CPU of the SITLs, the
companions and the fleet's own process, per process and in all). Each fleet is
:func:`tools.fleet.run_fleet` at ``--speedup 1``; "holds real time" is
:attr:`tools.fleet.FleetResult.holds_real_time` (every vehicle: 0 dropped, at least
:data:`tools.fleet.RECEIVED_MIN` of its samples, the SITL at :data:`tools.fleet.REALTIME_MIN`
of real time). Must not touch: the fleet, the pair, the processes.

Usage::

    python -m tools.bench_fleet [--start 2] [--max 32] [--duration 30] [--out DIR] [--json FILE]

There is no ``--baseline`` A/B: a fleet is a new capability, with nothing before it to fly.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

from tools.fleet import DEFAULT_SCENARIO, FleetConfig, FleetResult, run_fleet

DEFAULT_START = 2
DEFAULT_MAX = 32
DEFAULT_DURATION_S = 30.0
#: how much larger each fleet of the upward search is than the last
GROWTH = 2


def fleet_row(res: FleetResult) -> dict[str, object]:
    v = res.vehicles
    n = len(v)
    received = [x.samples / x.expected_samples for x in v if x.samples is not None and x.expected_samples]
    sitl, comp = res.cores("sitl"), res.cores("companion")
    return {
        "n": n, "holds": res.holds_real_time, "peak": res.peak_sitls,
        "min_received": min(received) if len(received) == n else None,
        "dropped": sum(x.dropped_total or 0 for x in v),
        "deadline_misses": sum(x.deadline_misses or 0 for x in v),
        "min_realtime": min((x.realtime_factor or 0.0) for x in v),
        "sitl_cores": sitl, "companion_cores": comp,
        "sitl_core_each": sitl / n, "companion_core_each": comp / n,
        "fleet_cores": res.fleet_cpu.steady_cores,
        "failed": [x.name for x in v if not x.ok],
    }


def table(rows: list[dict[str, object]]) -> str:
    head = ("| N | real time, 0 drops | most at once | min received | dropped | deadline misses | "
            "min sim/wall | SITLs (cores) | companions (cores) | per SITL | per companion | fleet process |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    cols = (("min_received", ".3f"), ("dropped", "d"), ("deadline_misses", "d"), ("min_realtime", ".3f"),
            ("sitl_cores", ".2f"), ("companion_cores", ".2f"), ("sitl_core_each", ".3f"),
            ("companion_core_each", ".3f"), ("fleet_cores", ".2f"))
    for r in rows:
        cells = ["-" if r[k] is None else format(r[k], fmt) for k, fmt in cols]
        lead = f"| {r['n']} | {'yes' if r['holds'] else 'no'} | {r['peak']} | "
        lines.append(lead + " | ".join(cells) + " |")
    return "\n".join(lines)


def search(start: int, limit: int, fly: object, quiet: bool = False) -> tuple[int, list[dict[str, object]]]:
    """The largest N in [1, limit] for which ``fly(N)`` holds (0 if not even ``start``/1 does)."""
    rows: list[dict[str, object]] = []
    seen: dict[int, bool] = {}

    def holds(n: int) -> bool:
        if n not in seen:
            row = fly(n)  # type: ignore[operator]
            rows.append(row)
            seen[n] = bool(row["holds"])
            if not quiet:
                print(table(rows[-1:]).splitlines()[-1], file=sys.stderr, flush=True)
        return seen[n]

    good, bad = 0, None
    n = max(1, start)
    while bad is None:
        if not holds(n):
            bad = n
        elif n >= limit:
            return n, _by_n(rows)
        else:
            good, n = n, min(n * GROWTH, limit)
    while bad - good > 1:  # the last that held and the first that did not: bisect between them
        mid = (good + bad) // 2
        if holds(mid):
            good = mid
        else:
            bad = mid
    return good, _by_n(rows)


def _by_n(rows: list[dict[str, object]]) -> list[dict[str, object]]:
    return sorted(rows, key=lambda r: int(r["n"]))  # type: ignore[call-overload]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.bench_fleet", description=__doc__.split("\n")[0])
    ap.add_argument("--start", type=int, default=DEFAULT_START, help=f"first N (default {DEFAULT_START})")
    ap.add_argument("--max", type=int, default=DEFAULT_MAX, help=f"largest N tried (default {DEFAULT_MAX})")
    ap.add_argument("--duration", type=float, default=DEFAULT_DURATION_S,
                    help=f"sim seconds each fleet flies (default {DEFAULT_DURATION_S:g})")
    ap.add_argument("--scenario", default=DEFAULT_SCENARIO)
    ap.add_argument("--out", type=Path, default=None, help="keep each fleet's records here (DIR/nN/)")
    ap.add_argument("--json", type=Path, default=None, help="write the rows here")
    a = ap.parse_args(argv)
    if not 1 <= a.start <= a.max:
        ap.error("need 1 <= --start <= --max")
    with tempfile.TemporaryDirectory(prefix="bench_fleet_") as tmp:
        root = a.out if a.out is not None else Path(tmp)

        def fly(n: int) -> dict[str, object]:
            res = run_fleet(FleetConfig(n=n, out=root / f"n{n}", scenario=a.scenario, speedup=1.0,
                                        duration_s=a.duration))
            return fleet_row(res)

        best, rows = search(a.start, a.max, fly)
    print(table(rows))
    print(f"\nlargest fleet at real time with 0 drops: N = {best} "
          f"({a.duration:g} s of {a.scenario} per vehicle; tried up to {a.max})")
    if a.json is not None:
        a.json.write_text(json.dumps({"best_n": best, "rows": rows}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
