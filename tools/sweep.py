"""Tolerance-bound sweep (the paper's Table 1): which thrust fault each controller tolerates.

``python -m tools.sweep [--vehicle pelican] [--magnitudes 0 1 2 ...] [--seeds N] [--out DIR]
[--scheduler tcp://HOST:8786 | --workers N] [--batch FLIGHTS]``; ``python -m tools.sweep
rotor-loss ...`` maps the rotor-loss landing's survivable region instead (:mod:`tools.sweep_rotor_loss`).

Owns: the sweep grid (fault types × magnitudes × controllers × seeds on the §5.2 rectangle),
the tolerance criterion, the bounds it derives, their markdown table beside Table 1, the
bounds TOML in the format :func:`companion.bounds.load_bounds` reads, where the batches fly (in
this process by default, on a Dask cluster's workers with ``--scheduler``/``--workers``: the same
rows for the same seeds), and the bridge that
builds the adaptive Thau observer's inputs for the batched simulator from
:mod:`companion.observers` (``sitl`` does not import the companion's estimator).
Must not touch: the simulator's or the observer's maths (it only configures them), the shipped
bounds file ``companion/bounds/pelican.toml`` (``--write-bounds`` writes where it is told).

Criterion (written into every output): a flight tolerates its fault when the vehicle does not
crash and the true position stays within ``--err-limit-m`` (1 m) of the reference r(t) for the
whole 300 s flight. A controller's bound for a fault type is the largest swept magnitude such
that it and every smaller swept magnitude are tolerated for every seed.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import math
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console
from rich.progress import (
    BarColumn,
    Progress,
    TaskProgressColumn,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from companion.bounds import load_bounds
from companion.model.vehicle import VehicleProfile
from companion.observers import ObserverConfig, kernel_inputs
from sitl.batch import JIT_ACTIVE, AtoInputs, BatchResult, VehicleSetup, run_batch, warm_up
from sitl.faults import Fault
from sitl.noise import NoiseConfig
from sitl.scenario import Scenario, load_scenario

PAPER_TABLE1_N = {"normal": 3.0, "pftc": 6.0, "aftc": 10.0}
LEVEL_OF = {"normal": "NA", "pftc": "PFTA", "aftc": "AFTA"}


class SweepError(ValueError):
    """Bad sweep arguments."""


@dataclass(frozen=True)
class FaultType:
    """A fault shape on the thrust channel (U_T) or on one rotor's thrust (``rotor`` > 0, the
    extension); the magnitude is in N either way; ``sign`` −1 is a loss of thrust."""

    name: str
    waveform: str
    frequency_hz: float = 0.0
    sign: float = 1.0
    rotor: int = 0

    def fault(self, magnitude_n: float, start_s: float, end_s: float | None) -> Fault:
        return Fault(target="rotor" if self.rotor else "thrust", kind="offset", rotor=self.rotor,
                     waveform=self.waveform, amplitude=self.sign * magnitude_n,  # type: ignore[arg-type]
                     frequency_hz=self.frequency_hz, start_s=start_s, end_s=end_s, relative_time=True)


FAULT_TYPES: dict[str, FaultType] = {
    "const_loss": FaultType("const_loss", "constant", sign=-1.0),
    "const_gain": FaultType("const_gain", "constant", sign=1.0),
    "sine_0.2hz": FaultType("sine_0.2hz", "sine", 0.2),   # paper eq. 44: 1/5 Hz
    "sine_0.02hz": FaultType("sine_0.02hz", "sine", 0.02),  # paper eq. 45: 1/50 Hz
    # extension: one rotor's thrust (it also rolls/pitches the vehicle by the arm length)
    "rotor1_loss": FaultType("rotor1_loss", "constant", sign=-1.0, rotor=1),
    "rotor1_sine_0.2hz": FaultType("rotor1_sine_0.2hz", "sine", 0.2, rotor=1),
}
THRUST_TYPES = tuple(n for n, f in FAULT_TYPES.items() if f.rotor == 0)


def ato_inputs(profile: VehicleProfile, cfg: ObserverConfig, dt_s: float) -> AtoInputs:
    """The companion's adaptive Thau observer (``companion.observers``) for samples ``dt_s`` apart."""
    params, coefficients = kernel_inputs(profile, cfg, dt_s=dt_s)
    return AtoInputs(dt_s=dt_s, params=params, coefficients=coefficients)


@dataclass(frozen=True)
class SweepPlan:
    base: Scenario
    fault_types: tuple[FaultType, ...]
    magnitudes_n: tuple[float, ...]
    controllers: tuple[str, ...]
    seeds: tuple[int, ...]
    fault_start_s: float
    err_limit_m: float

    def setups(self) -> list[tuple[str, str, float, int, VehicleSetup]]:
        out = []
        for ft in self.fault_types:
            for mag in self.magnitudes_n:
                for ctl in self.controllers:
                    for seed in self.seeds:
                        faults = (ft.fault(mag, self.fault_start_s, None),) if mag > 0.0 else ()
                        out.append((ft.name, ctl, mag, seed,
                                    VehicleSetup(ctl, faults, seed)))  # type: ignore[arg-type]
        return out


def bounds_from(rows: Sequence[dict[str, object]], plan: SweepPlan) -> dict[tuple[str, str], float]:
    """Largest magnitude m such that every swept magnitude ≤ m is tolerated for every seed."""
    out: dict[tuple[str, str], float] = {}
    for ft in plan.fault_types:
        for ctl in plan.controllers:
            bound = 0.0
            for mag in sorted(plan.magnitudes_n):
                ok = all(bool(r["tolerated"]) for r in rows
                         if r["fault"] == ft.name and r["controller"] == ctl and r["magnitude_n"] == mag)
                if not ok:
                    break
                bound = mag
            out[(ft.name, ctl)] = bound
    return out


def _fmt(values: Sequence[float]) -> str:
    return ", ".join(f"{v:g}" for v in values)


def criterion_text(err_limit_m: float, duration_s: float) -> str:
    return (f"tolerated = no crash and |p_true − r(t)| ≤ {err_limit_m:g} m at every control tick of the "
            f"{duration_s:g} s flight; bound = largest swept magnitude with it and all smaller magnitudes "
            "tolerated for every seed")


def markdown_table(bounds: dict[tuple[str, str], float], plan: SweepPlan, cap_n: float,
                   wall_s: float, n_flights: int) -> str:
    names = [ft.name for ft in plan.fault_types]
    thrust = [ft.name for ft in plan.fault_types if ft.rotor == 0] or names
    lines = [
        "# Tolerance bounds on the thrust channel (Table 1)",
        "",
        f"Vehicle `{plan.base.vehicle.name}`, §5.2 rectangle ({plan.base.duration_s:g} s), fault from "
        f"{plan.fault_start_s:g} s to the end; magnitudes {_fmt(plan.magnitudes_n)} N; "
        f"seeds {', '.join(str(s) for s in plan.seeds)}.",
        "",
        f"Criterion: {criterion_text(plan.err_limit_m, plan.base.duration_s)}.",
        "",
        f"Physical limit of a sustained thrust fault: min(m g, T_max − m g) = {cap_n:.2f} N.",
        "",
        "| level (controller) | paper Table 1 | " + " | ".join(names) + " | min over U_T faults (used) |",
        "|---|---|" + "---|" * len(names) + "---|",
    ]
    for ctl in plan.controllers:
        vals = [bounds[(n, ctl)] for n in names]
        used = min(bounds[(n, ctl)] for n in thrust)
        lines.append(f"| {LEVEL_OF[ctl]} ({ctl}) | ±{PAPER_TABLE1_N[ctl]:g} N | "
                     + " | ".join(f"{v:g} N" for v in vals) + f" | {used:g} N |")
    lines += ["", f"{n_flights} flights, sweep wall time {wall_s:.1f} s.", ""]
    return "\n".join(lines)


def bounds_toml(bounds: dict[tuple[str, str], float], plan: SweepPlan, cap_n: float, wall_s: float) -> str:
    """A bounds file for :func:`companion.bounds.load_bounds` (thrust from the sweep, the rest default)."""
    names = [ft.name for ft in plan.fault_types]
    thrust = [ft.name for ft in plan.fault_types if ft.rotor == 0]
    rotor = [ft.name for ft in plan.fault_types if ft.rotor != 0]
    if not thrust:
        raise SweepError("the bounds file needs at least one thrust-channel fault type")
    lv = {ctl: min(bounds[(n, ctl)] for n in thrust) for ctl in plan.controllers}
    na = lv.get("normal", 0.0)
    pf = max(na, lv.get("pftc", na))
    af = max(pf, lv.get("aftc", pf))
    mags = sorted(plan.magnitudes_n)
    step = min((b - a for a, b in zip(mags, mags[1:], strict=False)), default=1.0)
    # LevelBounds needs 0 < na: a controller that tolerates nothing swept gets half a step.
    na = na if na > 0.0 else 0.5 * step
    pf = max(pf, na)
    af = max(af, pf)
    rotor_line = ""
    if rotor:
        # rotor bounds go into the file as fractions of the hover ω² (the loader's unit):
        # a thrust offset A on one rotor is A / (b ω²_hover) = A / (m g / n) of hover
        per_rotor_n = plan.base.vehicle.weight_n / plan.base.vehicle.n_rotors
        rv = {ctl: min(bounds[(n, ctl)] for n in rotor) for ctl in plan.controllers}
        r_na = rv.get("normal", 0.0) or 0.5 * step
        r_pf = max(r_na, rv.get("pftc", r_na))
        r_af = max(r_pf, rv.get("aftc", r_pf))
        fr = [v / per_rotor_n for v in (r_na, r_pf, r_af)]
        rotor_line = (f"# rotor bounds {r_na:g} / {r_pf:g} / {r_af:g} N on one rotor, as fractions of hover:"
                      "\n"
                      f"rotor_frac_hover = {{ na = {fr[0]:.4g}, pfta = {fr[1]:.4g}, afta = {fr[2]:.4g} }}\n")
    per_type = "\n".join(
        f"#   {n}: " + ", ".join(f"{LEVEL_OF[c]} {bounds[(n, c)]:g} N" for c in plan.controllers)
        for n in names)
    return f"""# FTC bounds for the {plan.base.vehicle.name} profile from tools.sweep (batched SITL), not the
# paper's.
#
# Criterion: {criterion_text(plan.err_limit_m, plan.base.duration_s)}.
# Grid: faults {', '.join(names)} from {plan.fault_start_s:g} s to the end of the §5.2 rectangle;
# magnitudes {_fmt(plan.magnitudes_n)} N; seeds {', '.join(str(s) for s in plan.seeds)}.
# Bounds per fault type:
{per_type}
# The thrust bounds below are the minimum over the U_T fault types (the worst shape sets the level),
# made monotone (na <= pfta <= afta). The loader caps them at min(m g, T_max - m g) = {cap_n:.2f} N.
# Sweep wall time {wall_s:.1f} s. Torque bounds{"" if rotor else " and rotor bounds"} are the loader's
# defaults (as pelican.toml).
profile = "{plan.base.vehicle.name}"
description = "Thrust bounds measured by tools.sweep (criterion in the header)"

[severity]
thrust_n = {{ na = {na:g}, pfta = {pf:g}, afta = {af:g} }}
{rotor_line}"""


Rows = list[dict[str, object]]

#: most flights per task when the sweep runs on a Dask cluster: large enough that a task's kernel
#: call dwarfs its scheduling and pickling (~ms), small enough that a 10^5-flight sweep spreads
#: over hundreds of workers and shows progress; a smaller sweep is cut so every worker has a task
CLUSTER_BATCH = 200


def cluster_batch(n_flights: int, n_workers: int, most: int = CLUSTER_BATCH) -> int:
    """Flights per task: at most ``most``, and few enough that each worker gets one."""
    return max(1, min(most, math.ceil(n_flights / max(1, n_workers))))
#: per-vehicle outcome arrays of a BatchResult: what a sweep reads, joined across cluster tasks
OUTCOME_FIELDS = ("crashed", "crash_time_s", "max_pos_err_m", "rms_pos_err_m", "first_exceed_s",
                  "max_tilt_rad", "saturated_frac", "final_state", "touchdown_speed_m_s", "touchdown_time_s",
                  "disarmed", "spin_stable_after_s", "peak_axis_tilt_rad")


def _progress(description: str) -> Progress:
    """A rich progress bar on stderr (stdout carries the table)."""
    return Progress(TextColumn("{task.description}"), BarColumn(), TaskProgressColumn(),
                    TimeElapsedColumn(), TimeRemainingColumn(), console=Console(stderr=True))


def fly_batch(base: Scenario, setups: Sequence[VehicleSetup], ato: AtoInputs,
              err_limit_m: float) -> BatchResult:
    """One task of a cluster sweep: ``run_batch`` on a worker (it compiles or loads the kernel there)."""
    return run_batch(base, setups, ato=ato, err_limit_m=err_limit_m)


def join_results(parts: Sequence[BatchResult]) -> BatchResult:
    """The outcomes of consecutive batches as one result, vehicles in the order of ``parts``.

    A vehicle's flight depends on its own setup and seed only (its noise generator is its seed's),
    so batches split anywhere give the outcomes of one batch of all of them."""
    first = parts[0]
    arrays: dict[str, Any] = {f: np.concatenate([getattr(r, f) for r in parts]) for f in OUTCOME_FIELDS}
    joined = BatchResult(setups=tuple(s for r in parts for s in r.setups), duration_s=first.duration_s,
                         err_limit_m=first.err_limit_m, **arrays)
    joined.extra["final_psi_wrapped"] = np.concatenate([r.extra["final_psi_wrapped"] for r in parts])
    return joined


def _run_local(plan: SweepPlan, setups: list[VehicleSetup], ato: AtoInputs, progress: bool) -> BatchResult:
    if not progress:
        return run_batch(plan.base, setups, ato=ato, err_limit_m=plan.err_limit_m)
    with _progress("flying") as bar:
        task = bar.add_task(f"{len(setups)} flights", total=1.0)
        return run_batch(plan.base, setups, ato=ato, err_limit_m=plan.err_limit_m,
                         progress=lambda frac: bar.update(task, completed=frac))


def _run_cluster(plan: SweepPlan, setups: list[VehicleSetup], ato: AtoInputs, progress: bool,
                 client: Any, batch: int) -> BatchResult:
    from distributed import as_completed

    chunks = [setups[i:i + batch] for i in range(0, len(setups), batch)]
    # scattered once: every task reads the same scenario and observer inputs
    base_f, ato_f = client.scatter([plan.base, ato], broadcast=True)
    futures = [client.submit(fly_batch, base_f, chunk, ato_f, plan.err_limit_m, pure=False)
               for chunk in chunks]
    order = {f.key: k for k, f in enumerate(futures)}
    parts: list[BatchResult | None] = [None] * len(futures)
    with _progress("flying on the cluster") as bar:
        task = bar.add_task(f"{len(setups)} flights in {len(chunks)} tasks", total=len(setups),
                            visible=progress)
        for fut in as_completed(futures):
            res = fut.result()
            parts[order[fut.key]] = res
            bar.update(task, advance=res.n)
            fut.release()
    return join_results([p for p in parts if p is not None])


def run_sweep(plan: SweepPlan, ato: AtoInputs, progress: bool = True, *, client: Any = None,
              batch: int | None = None) -> tuple[Rows, float, BatchResult]:
    """Fly the plan: in this process (one batch), or on a Dask ``client``'s workers in tasks of
    ``batch`` flights (default :func:`cluster_batch`); the rows are the same either way for the
    same seeds."""
    items = plan.setups()
    setups = [s for *_, s in items]
    t0 = time.monotonic()
    if client is None:
        res = _run_local(plan, setups, ato, progress)
    else:
        if batch is None:
            batch = cluster_batch(len(setups), len(client.scheduler_info()["workers"]))
        res = _run_cluster(plan, setups, ato, progress, client, batch)
    wall = time.monotonic() - t0
    rows: list[dict[str, object]] = []
    for k, (fname, ctl, mag, seed, _) in enumerate(items):
        crashed = bool(res.crashed[k])
        err = float(res.max_pos_err_m[k])
        rows.append({
            "fault": fname, "controller": ctl, "magnitude_n": mag, "seed": seed,
            "tolerated": (not crashed) and err <= plan.err_limit_m,
            "crashed": crashed, "crash_time_s": float(res.crash_time_s[k]),
            "max_pos_err_m": err, "rms_pos_err_m": float(res.rms_pos_err_m[k]),
            "first_exceed_s": float(res.first_exceed_s[k]), "max_tilt_deg": math.degrees(res.max_tilt_rad[k]),
            "saturated_frac": float(res.saturated_frac[k]),
        })
    return rows, wall, res


@contextlib.contextmanager
def dask_client(scheduler: str | None, workers: int | None) -> Iterator[Any]:
    """A Dask client for ``--scheduler`` (an existing cluster) or ``--workers`` (a LocalCluster of
    processes on 127.0.0.1, no dashboard); None for neither (the in-process default)."""
    if scheduler is None and workers is None:
        yield None
        return
    try:
        from distributed import Client, LocalCluster
    except ImportError as e:
        raise SweepError("--scheduler/--workers need Dask distributed: pip install 'mavftc[cluster]'") from e
    if scheduler is not None:
        with Client(scheduler) as client:
            yield client
        return
    assert workers is not None
    with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None) as cluster, Client(cluster) as client:
        yield client


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if args[:1] == ["rotor-loss"]:
        # the survivable region of the rotor-loss landing (tools.sweep_rotor_loss)
        from tools.sweep_rotor_loss import main as rotor_loss_main

        return rotor_loss_main(args[1:])
    ap = argparse.ArgumentParser(prog="python -m tools.sweep", description=__doc__.split("\n")[0],
                                 epilog="python -m tools.sweep rotor-loss --help: the rotor-loss landing's "
                                        "survivable region")
    ap.add_argument("--vehicle", default="pelican", help="profile name or path (default pelican)")
    ap.add_argument("--scenario", default="rectangle_fault_free", help="base scenario (the §5.2 rectangle)")
    ap.add_argument("--magnitudes", type=float, nargs="+",
                    default=[0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 9.5, 10.0, 11.0, 12.0])
    ap.add_argument("--faults", nargs="+", default=list(THRUST_TYPES), choices=list(FAULT_TYPES),
                    help="fault types (default: the U_T ones; rotor1_* are the per-rotor extension)")
    ap.add_argument("--controllers", nargs="+", default=["normal", "pftc", "aftc"],
                    choices=["normal", "pftc", "aftc"])
    ap.add_argument("--seeds", type=int, default=2, help="noise seeds per grid point")
    ap.add_argument("--duration-s", type=float, default=None, help="flight length (default: the scenario's)")
    ap.add_argument("--fault-start-s", type=float, default=60.0)
    ap.add_argument("--err-limit-m", type=float, default=1.0)
    ap.add_argument("--pos-noise-power", type=float, default=1e-6,
                    help="band-limited position noise power P per axis (std = sqrt(P/0.01 s); 1e-6 -> 1 cm)")
    ap.add_argument("--bounds", default=None,
                    help="bounds file for the observer tuning (default: the vehicle's)")
    ap.add_argument("--observer-hz", type=float, default=100.0,
                    help="ATO sample rate (the companion's stream)")
    ap.add_argument("--out", default="out/sweep")
    ap.add_argument("--write-bounds", default=None, help="also write the bounds TOML here")
    ap.add_argument("--no-progress", action="store_true")
    where = ap.add_mutually_exclusive_group()
    where.add_argument("--scheduler", default=None, metavar="tcp://HOST:8786",
                       help="run the batches on this Dask scheduler's workers (docs/sweep.md)")
    where.add_argument("--workers", type=int, default=None, metavar="N",
                       help="run the batches on a LocalCluster of N worker processes on 127.0.0.1")
    ap.add_argument("--batch", type=int, default=None,
                    help=f"flights per cluster task (default: at most {CLUSTER_BATCH}, a task per worker "
                         "at least)")
    a = ap.parse_args(args)
    if a.seeds < 1:
        raise SweepError("--seeds must be >= 1")
    if a.workers is not None and a.workers < 1:
        raise SweepError("--workers must be >= 1")
    if a.batch is not None and a.batch < 1:
        raise SweepError("--batch must be >= 1")
    base = load_scenario(a.scenario)
    if a.vehicle != base.vehicle.name:
        from companion.model.vehicle import load_profile
        base = base.replace(vehicle=load_profile(a.vehicle))
    if a.duration_s is not None:
        base = base.replace(duration_s=a.duration_s)
    p = a.pos_noise_power
    base = base.replace(noise=NoiseConfig(sample_time_s=0.01, pos_power=(p, p, p)))
    settings = load_bounds(a.bounds or base.vehicle.name, base.vehicle)
    obs_cfg = settings.observer
    ato = ato_inputs(base.vehicle, obs_cfg, 1.0 / a.observer_hz)
    plan = SweepPlan(base, tuple(FAULT_TYPES[n] for n in a.faults), tuple(sorted(set(a.magnitudes))),
                     tuple(a.controllers), tuple(range(a.seeds)), a.fault_start_s, a.err_limit_m)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    n = len(plan.setups())
    print(f"sweep: {n} flights of {base.duration_s:g} s ({len(plan.fault_types)} fault types x "
          f"{len(plan.magnitudes_n)} magnitudes x {len(plan.controllers)} controllers x {a.seeds} seeds)",
          file=sys.stderr)
    t_jit = warm_up()  # compiling the kernel (~40 s, once; then numba's cache) is not the sweep's time
    print(f"kernel ready in {t_jit:.1f} s ({'numba' if JIT_ACTIVE else 'no JIT: plain Python, slow'})",
          file=sys.stderr)
    with dask_client(a.scheduler, a.workers) as client:
        if client is not None:
            workers = len(client.scheduler_info()["workers"])
            t_jit = max(client.run(warm_up).values(), default=0.0)  # as above: not the sweep's time
            batch = a.batch or cluster_batch(n, workers)
            print(f"cluster: {client.scheduler.address}, {workers} workers (kernel ready in {t_jit:.1f} s), "
                  f"{batch} flights per task", file=sys.stderr)
        rows, wall, _ = run_sweep(plan, ato, progress=not a.no_progress, client=client, batch=a.batch)
    bounds = bounds_from(rows, plan)
    cap = base.vehicle.max_tolerable_thrust_fault_n
    with (out / "results.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    md = markdown_table(bounds, plan, cap, wall, n)
    over = [(k, v) for k, v in bounds.items() if v > cap]
    if over:
        md += ("\nBounds above the physical limit (" + ", ".join(f"{c} {f}: {v:g} N" for (f, c), v in over)
               + "): a sine's mean is zero and its peak lasts briefly, so the altitude loop rides "
               "through the part beyond what the rotors can cancel; a sustained fault that large is not "
               "tolerable.\n")
    (out / "bounds.md").write_text(md)
    toml = bounds_toml(bounds, plan, cap, wall)
    (out / f"{base.vehicle.name}_sweep.toml").write_text(toml)
    load_bounds(out / f"{base.vehicle.name}_sweep.toml", base.vehicle)  # it must load as written
    if a.write_bounds:
        Path(a.write_bounds).write_text(toml)
    print(md)
    print(f"wrote {out / 'results.csv'}, {out / 'bounds.md'}, {out / (base.vehicle.name + '_sweep.toml')}"
          + (f", {a.write_bounds}" if a.write_bounds else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())


__all__ = ["CLUSTER_BATCH", "FAULT_TYPES", "SweepError", "SweepPlan", "ato_inputs", "bounds_from",
           "cluster_batch", "dask_client", "fly_batch", "join_results", "main", "run_sweep"]
