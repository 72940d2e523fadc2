"""``python -m tools.sweep rotor-loss``: the survivable region of the rotor-loss landing.

``python -m tools.sweep rotor-loss [--profile pelican] [--heights 1 2 5 10 ...] [--rotors 1 2 3 4]
[--speeds 0 0.25 1 2] [--isolation-ms 30 56 100] [--seeds 3] [--out DIR]``

Owns: the grid (onset height × lost rotor × horizontal speed × isolation delay × noise seed),
the flights that stand for each grid point (:func:`base_scenario`: a hover, or a straight leg at
the speed, the rotor switched off once the vehicle is flying at it), the survival criterion, and
the map as markdown tables (docs/rotor_loss.md §10) and CSV. Must not touch: the simulator, the
law (it configures :func:`sitl.batch.run_batch`, which flies the same law as the Simulator).

Criterion (written into every output): a flight survives when it touches down without a crash
(the SITL's contact limits: ≤ 1 m/s and ≤ 30° tilt) and is disarmed; a grid point (height, speed,
delay) is survivable for a rotor when every seed survives. The isolation delay is onset → the
command taking effect (the companion's measured ESC isolation is 30 ms, docs/rotor_loss.md §9).
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from companion.model.vehicle import load_profile
from sitl.batch import JIT_ACTIVE, BatchResult, VehicleSetup, run_batch, warm_up
from sitl.faults import Fault
from sitl.scenario import InitialState, Scenario, load_scenario
from sitl.trajectory import TrajectoryConfig, Waypoint

#: the scenario whose vehicle, rates, sensor noise, contact limits and [rotor_loss] design the
#: grid flies (10 m hover, rotor 1 off; its height, trajectory and fault are replaced)
BASE_SCENARIO = "rotor_loss_hover"
#: the vehicle hovers this long at its start before the leg begins [s]
HOLD_S = 5.0
#: the rotor is lost this long into the leg (or the hover), the cascade's tracking settled [s]
LEAD_S = 15.0
#: the flight after the onset: the descent at the mode's speed and its spin-up, per metre of
#: onset height, and a margin for the touchdown and the disarm (tools.rotor_loss's sizing) [s]
DESCENT_S_PER_M = 3.0
AFTER_ONSET_MARGIN_S = 12.0
#: the rectangle's leg speed (§5.2: 15 m in 60 s) [m/s], one of the default speeds
RECTANGLE_SPEED_M_S = 0.25
MS_PER_S = 1000.0


class RotorLossSweepError(ValueError):
    """Bad sweep arguments."""


def onset_s() -> float:
    return HOLD_S + LEAD_S


def base_scenario(profile: str, height_m: float, speed_m_s: float, max_isolation_s: float) -> Scenario:
    """The flight of one (height, speed): a hover at ``height_m``, or a hold there and a straight
    leg north at ``speed_m_s`` lasting past the flight's end; long enough for the slowest
    command and the descent."""
    sc = load_scenario(BASE_SCENARIO)
    start = (0.0, 0.0, height_m)
    duration = onset_s() + max_isolation_s + DESCENT_S_PER_M * height_m + AFTER_ONSET_MARGIN_S
    if speed_m_s == 0.0:
        traj = TrajectoryConfig(kind="hover", pos_m=start)
    else:
        end_s = duration + HOLD_S
        leg_m = speed_m_s * (end_s - HOLD_S)
        traj = TrajectoryConfig(kind="waypoints", waypoints=(
            Waypoint(0.0, start), Waypoint(HOLD_S, start), Waypoint(end_s, (leg_m, 0.0, height_m))))
    return sc.replace(name=f"rotor_loss_sweep_{height_m:g}m_{speed_m_s:g}ms", vehicle=load_profile(profile),
                      initial=InitialState(pos_m=start), trajectory=traj, faults=(), duration_s=duration)


def lost_rotor(rotor: int) -> Fault:
    return Fault(target="rotor", kind="total_loss", rotor=rotor, start_s=onset_s())


@dataclass(frozen=True)
class Plan:
    profile: str
    heights_m: tuple[float, ...]
    rotors: tuple[int, ...]
    speeds_m_s: tuple[float, ...]
    isolations_s: tuple[float, ...]
    seeds: tuple[int, ...]

    def setups(self) -> list[tuple[int, float, int, VehicleSetup]]:
        """(rotor, isolation, seed, setup) of one (height, speed) batch."""
        return [(r, iso, seed, VehicleSetup("normal", (lost_rotor(r),), seed, r, iso))
                for r in self.rotors for iso in self.isolations_s for seed in self.seeds]

    @property
    def n_flights(self) -> int:
        return len(self.heights_m) * len(self.speeds_m_s) * len(self.setups())


Row = dict[str, object]


def _rows(height_m: float, speed_m_s: float, items: Sequence[tuple[int, float, int, VehicleSetup]],
          res: BatchResult) -> list[Row]:
    rows: list[Row] = []
    for k, (rotor, iso, seed, _) in enumerate(items):
        crashed = bool(res.crashed[k])
        td = float(res.touchdown_speed_m_s[k])
        rows.append({
            "height_m": height_m, "speed_m_s": speed_m_s, "rotor": rotor, "isolation_ms": iso * MS_PER_S,
            "seed": seed, "survived": (not crashed) and not math.isnan(td) and bool(res.disarmed[k]),
            "crashed": crashed, "touchdown_speed_m_s": td, "touchdown_time_s": float(res.touchdown_time_s[k]),
            "spin_stable_after_s": float(res.spin_stable_after_s[k]),
            "peak_axis_tilt_deg": math.degrees(float(res.peak_axis_tilt_rad[k])),
        })
    return rows


def run_plan(plan: Plan, progress: bool = True) -> tuple[list[Row], float]:
    """Every (height, speed) as one batch of rotors × delays × seeds; the rows and the wall time."""
    items = plan.setups()
    rows: list[Row] = []
    t0 = time.monotonic()
    n_done = 0
    for h in plan.heights_m:
        for v in plan.speeds_m_s:
            base = base_scenario(plan.profile, h, v, max(plan.isolations_s))
            res = run_batch(base, [s for *_, s in items])
            rows += _rows(h, v, items, res)
            n_done += len(items)
            if progress:
                print(f"  {n_done}/{plan.n_flights} flights ({h:g} m, {v:g} m/s) "
                      f"{time.monotonic() - t0:.0f} s", file=sys.stderr, flush=True)
    return rows, time.monotonic() - t0


def _cell(rows: Sequence[Row], rotors: Sequence[int]) -> str:
    """One grid point over rotors and seeds: ✓ (every rotor, every seed) or the rotors that do not
    survive, and the largest touchdown speed (the worst crash where one crashed)."""
    failed = sorted({int(r["rotor"]) for r in rows if not r["survived"]})  # type: ignore[call-overload]
    speeds = [float(r["touchdown_speed_m_s"]) for r in rows]  # type: ignore[arg-type]
    worst = max((s for s in speeds if not math.isnan(s)), default=math.nan)
    if not failed:
        return f"✓ {worst:.2f}"
    which = "all" if len(failed) == len(rotors) else "rotor " + ",".join(str(r) for r in failed)
    return f"✗ {which} ({worst:.1f})"


def markdown(rows: Sequence[Row], plan: Plan, wall_s: float, command: str) -> str:
    out = [f"`{command}`", "",
           f"{plan.n_flights} flights ({plan.profile}, {len(plan.seeds)} seed(s) of sensor noise each), "
           f"{wall_s:.0f} s wall. A cell: ✓ every rotor ({', '.join(map(str, plan.rotors))}) and every seed "
           "touched down without a crash and disarmed, and the largest touchdown speed [m/s]; ✗ the rotors "
           "that did not (every one: all), and the largest touchdown speed among the flights [m/s].", ""]
    for iso in plan.isolations_s:
        ms = iso * MS_PER_S
        out += [f"**Isolation delay {ms:g} ms** (onset → command)", "",
                "| onset height [m] | " + " | ".join(f"{v:g} m/s" for v in plan.speeds_m_s) + " |",
                "|---|" + "---|" * len(plan.speeds_m_s)]
        for h in plan.heights_m:
            cells = [_cell([r for r in rows if r["height_m"] == h and r["speed_m_s"] == v
                            and r["isolation_ms"] == ms], plan.rotors) for v in plan.speeds_m_s]
            out.append(f"| {h:g} | " + " | ".join(cells) + " |")
        out.append("")
    return "\n".join(out)


def _floats(text: Sequence[str]) -> tuple[float, ...]:
    return tuple(sorted({float(x) for x in text}))


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.sweep rotor-loss", description=__doc__.split("\n")[0])
    ap.add_argument("--profile", default="pelican")
    ap.add_argument("--heights", nargs="+", default=["1", "2", "3", "5", "7", "10", "15", "20", "30"],
                    help="onset heights [m]")
    ap.add_argument("--rotors", nargs="+", type=int, default=[1, 2, 3, 4])
    ap.add_argument("--speeds", nargs="+", default=["0", str(RECTANGLE_SPEED_M_S), "1", "2"],
                    help="horizontal speed at the onset [m/s] (0: hover)")
    ap.add_argument("--isolation-ms", nargs="+", default=["30", "56", "100"],
                    help="onset → command [ms] (the companion's ESC isolation: 30)")
    ap.add_argument("--seeds", type=int, default=3, help="sensor-noise seeds per grid point")
    ap.add_argument("--out", default="out/sweep_rotor_loss")
    ap.add_argument("--no-progress", action="store_true")
    args = list(sys.argv[1:] if argv is None else argv)
    a = ap.parse_args(args)
    if a.seeds < 1:
        raise RotorLossSweepError("--seeds must be >= 1")
    plan = Plan(a.profile, _floats(a.heights), tuple(sorted(set(a.rotors))), _floats(a.speeds),
                tuple(ms / MS_PER_S for ms in _floats(a.isolation_ms)), tuple(range(1, a.seeds + 1)))
    if min(plan.heights_m) <= 0.0 or min(plan.speeds_m_s) < 0.0 or min(plan.isolations_s) < 0.0:
        raise RotorLossSweepError("heights must be > 0, speeds and delays >= 0")
    print(f"rotor-loss sweep: {plan.n_flights} flights", file=sys.stderr)
    t_jit = warm_up()
    print(f"kernel ready in {t_jit:.1f} s ({'numba' if JIT_ACTIVE else 'no JIT: plain Python, slow'})",
          file=sys.stderr)
    rows, wall = run_plan(plan, progress=not a.no_progress)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    with (out / "results.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    md = markdown(rows, plan, wall, " ".join(["python -m tools.sweep rotor-loss", *args]))
    (out / "map.md").write_text(md)
    print(md)
    print(f"wrote {out / 'results.csv'}, {out / 'map.md'}", file=sys.stderr)
    return 0


__all__ = ["Plan", "RotorLossSweepError", "base_scenario", "lost_rotor", "main", "markdown", "run_plan"]
