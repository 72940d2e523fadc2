"""``python -m tools.rotor_loss``: fly the rotor-loss landing offline and measure it.

Owns: the measurements of issue 15 item 4 over seeds, rotors, onset heights and the rectangle
(touchdown speed, crash, disarm, time from onset to the spin-stabilised state, peak tilt of the
spin axis, lowest altitude), the search for the lowest survivable onset height, and the descent
figure (altitude, spin rate, axis tilt, rotor commands). Must not touch: the simulator's or the
law's internals (it runs scenarios through :func:`sitl.offline.run` and reads the trace).
Output goes where ``--out`` says; nothing is committed.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from companion.model.vehicle import load_profile
from sitl.offline import run
from sitl.rotor_loss import STABLE_HOLD_S, STABLE_RATE_FRAC, STABLE_TILT_RAD, axis_up, solve_equilibrium
from sitl.scenario import InitialState, Scenario, load_scenario
from sitl.sim import EventKind
from sitl.trace import Trace
from sitl.trajectory import TrajectoryConfig

#: spin-stabilised: sitl.rotor_loss's STABLE_* (the batched simulator measures the same)
#: the flight after touchdown that the run still needs (motors off, disarm) [s]
AFTER_TOUCHDOWN_S = 2.0
#: upper bound of a fall-and-descent from the onset height at the mode's speed, per metre [s/m]
DESCENT_S_PER_M = 3.0
RECTANGLE_SIDE_M = 15.0
RECTANGLE_DURATION_S = 300.0
RECTANGLE_HOLD_S = 30.0
#: the rectangle's onset: mid first leg, at 0.25 m/s
RECTANGLE_ONSET_S = 60.0
HOVER_ONSET_S = 10.0
#: onset-height bisection stops at this resolution [m]
HEIGHT_RESOLUTION_M = 1.0
#: isolation-time bisection stops at this resolution [s]
ISOLATION_RESOLUTION_S = 0.01


@dataclass(frozen=True)
class LandingOutcome:
    rotor: int
    seed: int
    height_m: float
    landed: bool
    crashed: bool
    disarmed: bool
    touchdown_speed_m_s: float
    stabilised_after_s: float  # NaN: never
    peak_axis_tilt_deg: float
    max_sink_m_s: float
    stabilised_at_m: float  # altitude when spin-stabilised (NaN: never)
    drift_m: float


def scenario(profile: str, rotor: int, height_m: float, isolation_s: float, seed: int, rectangle: bool,
             second_rotor: int = 0) -> Scenario:
    sc = load_scenario("rotor_loss_hover")
    onset = RECTANGLE_ONSET_S if rectangle else HOVER_ONSET_S
    traj = (TrajectoryConfig(kind="rectangle", pos_m=(0.0, 0.0, height_m), side_m=RECTANGLE_SIDE_M,
                             duration_s=RECTANGLE_DURATION_S, hold_s=RECTANGLE_HOLD_S) if rectangle
            else TrajectoryConfig(kind="hover", pos_m=(0.0, 0.0, height_m)))
    fault = dataclasses.replace(sc.faults[0], rotor=rotor, start_s=onset)
    faults = (fault,) if not second_rotor else (fault, dataclasses.replace(fault, rotor=second_rotor,
                                                                           start_s=onset + isolation_s + 2.0))
    return sc.replace(vehicle=load_profile(profile), initial=InitialState(pos_m=(0.0, 0.0, height_m)),
                      trajectory=traj, faults=faults, seed=seed,
                      rotor_loss=dataclasses.replace(sc.rotor_loss, command_rotor=rotor,
                                                     isolation_time_s=isolation_s),
                      duration_s=onset + isolation_s + DESCENT_S_PER_M * height_m + 10.0 + AFTER_TOUCHDOWN_S)


def axis_tilt_rad(tr: Trace, axis_body: tuple[float, float, float]) -> np.ndarray:
    """Tilt from vertical of the body-fixed spin axis n̄: the z row of R (ZYX Euler) times n̄."""
    up = axis_up(tr.state[:, 6], tr.state[:, 7], *axis_body)
    return np.arccos(np.clip(up, -1.0, 1.0))


def measure(sc: Scenario) -> tuple[LandingOutcome, Trace]:
    tr = run(sc, stop_on_crash=True)
    rl = sc.rotor_loss
    onset = min(f.start_s for f in sc.faults)
    eq = solve_equilibrium(sc.vehicle, rl.command_rotor, rl)
    t = tr.time_s
    after = t >= onset
    tilt = axis_tilt_rad(tr, eq.axis_body)
    td = [e for e in tr.events if e.kind == EventKind.TOUCHDOWN]
    td_t = td[0].time_s if td else math.inf
    flying = after & (t < td_t)
    rate_ok = np.abs(tr.state[:, 11] - eq.yaw_rate_rad_s) < STABLE_RATE_FRAC * abs(eq.yaw_rate_rad_s)
    ok = rate_ok & (tilt < STABLE_TILT_RAD)
    stable = math.nan
    stable_z = math.nan
    dt = float(t[1] - t[0])
    need = round(STABLE_HOLD_S / dt)
    run_len = 0
    for k in np.flatnonzero(flying):
        run_len = run_len + 1 if ok[k] else 0
        if run_len >= need:
            stable = float(t[k - need + 1]) - onset
            stable_z = float(tr.state[k - need + 1, 2])
            break
    cmd_s = sc.rotor_loss_command_s or onset
    held = (t >= cmd_s) & flying
    peak = float(np.degrees(np.max(tilt[held]))) if np.any(held) else math.nan
    kinds = [e.kind for e in tr.events]
    speed = float(td[0].detail.split()[2]) if td else math.nan
    xy = tr.state[after, :2]
    ref = tr.state[np.searchsorted(t, onset), :2]
    crashed = EventKind.CRASH in kinds
    out = LandingOutcome(rl.command_rotor, sc.seed, sc.initial.pos_m[2], bool(td) and not crashed, crashed,
                         EventKind.DISARMED in kinds, speed, stable, peak,
                         float(-np.min(tr.state[flying, 5])), stable_z,
                         float(np.max(np.hypot(*(xy - ref).T))))
    return out, tr


def _boundary(lands: Callable[[float], bool], good: float, bad: float, resolution: float) -> float:
    """Bisect between a value it lands from (``good``) and one it does not (``bad``): the last
    good value within ``resolution`` of the boundary."""
    while abs(good - bad) > resolution:
        mid = 0.5 * (good + bad)
        if lands(mid):
            good = mid
        else:
            bad = mid
    return good


def lowest_survivable_m(profile: str, rotor: int, isolation_s: float, lo: float, hi: float) -> float:
    """The lowest onset height between a crash at ``lo`` and a landing at ``hi`` (seed 1).

    Survival is not monotonic in the height near the ground (a vehicle that touches down before
    it has sunk fast lands too): give ``lo`` above that band (see a ``--height`` scan)."""
    def lands(h: float) -> bool:
        return measure(scenario(profile, rotor, h, isolation_s, 1, False))[0].landed

    return _boundary(lands, hi, lo, HEIGHT_RESOLUTION_M) if lands(hi) else math.inf


def longest_isolation_s(profile: str, rotor: int, height_m: float, hi: float) -> float:
    """The longest isolation time up to ``hi`` it still lands from at ``height_m`` (seed 1)."""
    def lands(iso: float) -> bool:
        return measure(scenario(profile, rotor, height_m, iso, 1, False))[0].landed

    if not lands(0.0):
        return math.nan
    return hi if lands(hi) else _boundary(lands, 0.0, hi, ISOLATION_RESOLUTION_S)


def figure(tr: Trace, sc: Scenario, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rl = sc.rotor_loss
    eq = solve_equilibrium(sc.vehicle, rl.command_rotor, rl)
    td = [e.time_s for e in tr.events if e.kind == EventKind.TOUCHDOWN]
    end_s = td[0] + AFTER_TOUCHDOWN_S if td else math.inf
    keep = tr.time_s <= end_s
    t = tr.time_s[keep]
    state, cmd = tr.state[keep], tr.rotor_cmd_omega_sq[keep]
    fig, ax = plt.subplots(4, 1, figsize=(8, 10), sharex=True)
    ax[0].plot(t, state[:, 2])
    ax[0].set_ylabel("altitude [m]")
    ax[1].plot(t, state[:, 11], label="r")
    ax[1].axhline(eq.yaw_rate_rad_s, ls="--", c="k", lw=0.8, label="equilibrium")
    ax[1].set_ylabel("spin rate [rad/s]")
    ax[1].legend()
    tilt = np.degrees(axis_tilt_rad(tr, eq.axis_body))[keep]
    cmd_s = sc.rotor_loss_command_s
    flown = (t >= (cmd_s if cmd_s is not None else math.inf)) & (t < (td[0] if td else math.inf))
    ax[2].plot(t, np.where(flown, tilt, np.nan))
    ax[2].set_ylabel("spin axis tilt [deg]")
    for i in range(cmd.shape[1]):
        ax[3].plot(t, cmd[:, i], label=f"rotor {i + 1}")
    ax[3].set_ylabel("command ω² [rad²/s²]")
    ax[3].set_xlabel("time [s]")
    ax[3].legend()
    for a in ax:
        for f in sc.faults:
            a.axvline(f.start_s, c="r", lw=0.8)
        if (c := sc.rotor_loss_command_s) is not None:
            a.axvline(c, c="g", lw=0.8)
    fig.suptitle(f"{sc.vehicle.name}: rotor {rl.command_rotor} lost at {sc.initial.pos_m[2]:g} m "
                 f"(red), rotor-loss landing from {rl.isolation_time_s:g} s later (green)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _row(o: LandingOutcome) -> str:
    outcome = "landed" if o.landed else "CRASH" if o.crashed else "-"
    disarmed = "-" if o.crashed else "yes" if o.disarmed else "no"
    return (f"| {o.rotor} | {o.seed} | {o.height_m:g} | {outcome} | "
            f"{disarmed} | {o.touchdown_speed_m_s:.2f} | {o.stabilised_after_s:.2f} | "
            f"{o.peak_axis_tilt_deg:.1f} | {o.max_sink_m_s:.2f} | {o.stabilised_at_m:.2f} | "
            f"{o.drift_m:.2f} |")


HEADER = ("| rotor | seed | onset m | outcome | disarmed | touchdown m/s | stabilised after s "
          "| peak axis tilt deg | max sink m/s | stabilised at m | drift m |\n"
          "|---|---|---|---|---|---|---|---|---|---|---|")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.rotor_loss", description=__doc__.split("\n")[0])
    ap.add_argument("--profile", default="pelican")
    ap.add_argument("--rotors", default="1,2,3,4")
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--height", default="10", help="onset height(s) [m], comma-separated")
    ap.add_argument("--isolation", type=float, default=0.3, help="onset → command [s]")
    ap.add_argument("--rectangle", action="store_true", help="onset mid first leg of the paper's rectangle")
    ap.add_argument("--second-rotor", type=int, default=0, help="lose this rotor too, 2 s after the command")
    ap.add_argument("--lowest", action="store_true",
                    help="bisect the lowest survivable onset height above --height (a crash there)")
    ap.add_argument("--longest-isolation", action="store_true",
                    help="bisect the longest survivable isolation time (up to --isolation) at --height")
    ap.add_argument("--figure", type=Path, default=None, help="write the descent figure of rotor 1, seed 1")
    args = ap.parse_args(argv)
    rotors = [int(r) for r in args.rotors.split(",")]
    heights = [float(h) for h in args.height.split(",")]
    if args.lowest:
        print("| rotor | isolation s | lowest survivable onset m |\n|---|---|---|")
        for r in rotors:
            low = lowest_survivable_m(args.profile, r, args.isolation, heights[0], 120.0)
            print(f"| {r} | {args.isolation:g} | {low:g} |")
        return 0
    if args.longest_isolation:
        print("| rotor | onset m | longest survivable isolation s |\n|---|---|---|")
        for r in rotors:
            for h in heights:
                longest = longest_isolation_s(args.profile, r, h, args.isolation)
                print(f"| {r} | {h:g} | {longest:g} |")
        return 0
    print(HEADER)
    n_ok = n = 0
    for h in heights:
        for r in rotors:
            for seed in range(1, args.seeds + 1):
                sc = scenario(args.profile, r, h, args.isolation, seed, args.rectangle, args.second_rotor)
                out, tr = measure(sc)
                print(_row(out), flush=True)
                n += 1
                n_ok += out.landed and out.disarmed and out.touchdown_speed_m_s <= 1.0
                if args.figure is not None and r == rotors[0] and seed == 1 and h == heights[0]:
                    figure(tr, sc, args.figure)
    print(f"\n{n_ok}/{n} landed at <= 1 m/s and disarmed", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
