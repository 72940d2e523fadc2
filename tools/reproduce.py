"""``python -m tools.reproduce``: regenerate the paper's §5 results and put them beside its statements.

Owns: which runs each figure needs (:data:`RUNS`, :data:`FIGURE_RUNS`), making them — offline
(:func:`sitl.offline.run`, no network) where only the controller matters, the UDP pair
(:mod:`tools.pair`) wherever the companion takes part — and ``DIR/report.md``: our numbers in a
table beside the paper's, with what was done where the paper is wrong (docs/paper_errata.md).
Must not touch: the simulator, the companion, the metrics' math or the figures' drawing.

Usage::

    python -m tools.reproduce --out DIR [--figures 6,7,21] [--speedup X] [--reuse]

``--reuse`` keeps runs already in DIR (offline ``trace.npz``; pair runs whose ``pair.json`` says
they finished) so figures can be redrawn without flying again. Everything is scored on sim time.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from tools import figures as F
from tools import metrics as M
from tools.pair import (
    REPO,
    PairConfig,
    PairData,
    PairSummary,
    Strategy,
    md_cell,
    read_pair,
    run_pair,
    scenario_reference_m,
    summarize,
    timeline_marks,
    write_pair_report,
)

if TYPE_CHECKING:
    from sitl.scenario import Scenario
    from sitl.trace import Trace

#: the slowest contact that counts as a safe parking landing (the touchdown-speed requirement)
TOUCHDOWN_SPEED_MAX_M_S = 0.6

#: the fatal-fault pair run stops here: touchdown is at ~165 s and nothing happens after it
FATAL_DURATION_S = 200.0


@dataclass(frozen=True)
class RunSpec:
    kind: str  # "offline" or "pair"
    scenario: str
    strategy: Strategy = Strategy.AUTO
    controller: str | None = None  # offline: override the scenario's controller
    fault_free: bool = False  # offline: drop the scenario's faults
    bounds: str | None = None  # pair: a shipped bounds file (companion/bounds/<name>.toml)
    duration_s: float | None = None
    label: str = ""


RUNS: dict[str, RunSpec] = {
    "s1f2_free": RunSpec("offline", "scenario1_f2", fault_free=True, label="fault-free"),
    "s1f2": RunSpec("offline", "scenario1_f2", label="fault f2 = 1/50 Hz"),
    "rect_free": RunSpec("offline", "rectangle_fault_free", label="fault-free"),
    "slight_normal": RunSpec("offline", "rectangle_slight", label="normal"),
    "slight_pftc": RunSpec("offline", "rectangle_slight", controller="pftc", label="PFTC"),
    "serious_normal": RunSpec("offline", "rectangle_serious", label="normal"),
    "serious_pftc": RunSpec("offline", "rectangle_serious", controller="pftc", label="PFTC"),
    "p_s1f1": RunSpec("pair", "scenario1_f1", Strategy.NONE),
    "p_s1f2": RunSpec("pair", "scenario1_f2", Strategy.NONE),
    "p_s2": RunSpec("pair", "scenario2_rotor2", Strategy.NONE),
    # The paper's noise cases fly with the shipped noisy-flight bounds (docs/observers.md): thrust
    # ωb = 3 rad/s (10 passes too much altitude noise) and the detection threshold raised by the
    # configured thrust disturbance (else the disturbance's random walk trips it before the fault).
    "p_noise_act": RunSpec("pair", "noise_actuator", Strategy.NONE, bounds="pelican_noisy"),
    "p_noise_alt": RunSpec("pair", "noise_altitude_sensor", Strategy.NONE, bounds="pelican_noisy"),
    "p_slight_aftc": RunSpec("pair", "rectangle_slight", Strategy.AFTC, label="AFTC (companion)"),
    "p_serious_auto": RunSpec("pair", "rectangle_serious", Strategy.AUTO, label="AFTC (companion, auto)"),
    "p_fatal": RunSpec("pair", "rectangle_fatal", Strategy.AUTO, duration_s=FATAL_DURATION_S),
}

FIGURE_RUNS: dict[int, tuple[str, ...]] = {
    6: ("p_s1f1",), 7: ("p_s1f2",), 8: ("s1f2_free",), 9: ("s1f2_free", "s1f2"), 10: ("s1f2_free", "s1f2"),
    11: ("s1f2_free", "s1f2"), 12: ("p_s2",), 13: ("p_s2",), 14: ("p_noise_act",), 15: ("p_noise_alt",),
    16: ("rect_free",), 17: ("rect_free", "slight_normal", "slight_pftc", "p_slight_aftc"),
    18: ("rect_free", "slight_normal", "slight_pftc", "p_slight_aftc"),
    19: ("serious_normal", "serious_pftc"),
    20: ("p_serious_auto",), 21: ("p_fatal",), 22: ("p_fatal",), 23: ("p_fatal",), 24: ("p_fatal",),
}


class ReproduceError(RuntimeError):
    """A run needed for a figure failed (the pair's message names the process)."""


# -- making the runs ---------------------------------------------------------------------------
def offline_scenario(spec: RunSpec) -> Scenario:
    from sitl.scenario import load_scenario

    sc = load_scenario(spec.scenario)
    if spec.fault_free:
        sc = sc.replace(faults=(), name=f"{sc.name}_fault_free")
    if spec.controller is not None:
        sc = sc.replace(controller=spec.controller, name=f"{sc.name}_{spec.controller}")
    return sc


def run_offline(name: str, spec: RunSpec, out: Path, reuse: bool) -> Trace:
    from sitl.offline import run
    from sitl.trace import Trace

    d = out / "runs" / name
    if reuse and (d / "trace.npz").exists():
        return Trace.load(d)
    t0 = time.perf_counter()
    tr = run(offline_scenario(spec))
    tr.save(d)
    print(f"  offline {name}: {spec.scenario} in {time.perf_counter() - t0:.1f} s", flush=True)
    return tr


def run_pair_spec(name: str, spec: RunSpec, out: Path, speedup: float, reuse: bool) -> tuple[PairData, Path]:
    """Fly (or reuse) a pair run; returns its records and the scenario file the SITL flew."""
    d = out / "runs" / name
    meta = d / "pair.json"
    if reuse and meta.exists():
        info = json.loads(meta.read_text())
        if info.get("error") is None:
            return read_pair(d), Path(info["scenario_file"])
    bounds = None if spec.bounds is None else REPO / "companion" / "bounds" / f"{spec.bounds}.toml"
    cfg = PairConfig(spec.scenario, d, speedup=speedup, strategy=spec.strategy, bounds=bounds,
                     duration_s=spec.duration_s)
    run = run_pair(cfg)
    write_pair_report(run)
    print(f"  pair {name}: {spec.scenario} ({spec.strategy.value}) in {run.wall_s:.1f} s wall", flush=True)
    if run.error is not None:
        raise ReproduceError(f"pair run {name} failed: {run.error}")
    return read_pair(d), run.scenario_path


# -- scoring helpers ---------------------------------------------------------------------------
def _aligned(data: PairData, column: str, truth: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t_ms, est, tru = M.common_samples(data.trace["t_boot_ms"], data.trace[column], data.truth_t_ms, truth)
    return t_ms / 1000.0, est, tru


def _flight(data: PairData, scenario_path: Path, label: str, marks: tuple[tuple[float, str], ...] = ()
            ) -> F.Flight:
    ref = scenario_reference_m(scenario_path, data.truth_t_s)
    return F.Flight(label, data.truth_t_s, data.truth_pos_m, ref, marks)


def _offline_tracking(tr: Trace, t0_s: float, t1_s: float) -> M.TrackingScore:
    return M.tracking_error(tr.time_s, tr.pos_m, tr.reference_pos_m, t0_s, t1_s)


def _crash_text(tr: Trace) -> str:
    ev = tr.events_of("crash")
    return f"crash at {ev[0].time_s:.1f} s" if ev else "no crash"


def _fault_window(sc_name: str) -> tuple[float, float]:
    from sitl.scenario import load_scenario

    f = load_scenario(sc_name).faults[0]
    return f.start_s, (f.end_s if f.end_s is not None else load_scenario(sc_name).duration_s)


# -- the report ------------------------------------------------------------------------------------
Row = tuple[str, str, str, str]  # (result, the paper, ours, note)


def fatal_section(data: PairData, summary: PairSummary, scenario_path: Path, out: Path,
                  figures: set[int]) -> tuple[list[Row], list[Path]]:
    """Figs. 21-24 and the §5.2 fault-parking rows (also what ``make demo`` shows)."""
    p = summary.parking
    rows: list[Row] = []
    paths: list[Path] = []
    bound_n = data.parking_bound_n
    marks = tuple(timeline_marks(summary))
    win = (110.0, min(float(data.truth_t_s[-1]), 175.0)) if len(data.truth_t_s) else (0.0, 1.0)
    if 21 in figures:
        flight = _flight(data, scenario_path, "AFTC → fault parking", marks)
        if p is not None and p.hover_s is not None:
            # from the hover on the vehicle holds and lands where it is: the rectangle no longer applies
            ref = flight.ref_m.copy()
            ref[flight.t_s >= p.hover_s] = np.nan
            flight = F.Flight(flight.label, flight.t_s, flight.pos_m, ref, flight.marks)
        paths.append(F.trajectory_figure(out, 21, [flight]))
    if 22 in figures:
        paths.append(F.parking_altitude_figure(out, data.truth_t_s, data.truth_pos_m[:, 2],
                                               data.truth_vel_m_s[:, 2], data.truth_euler_rad, marks, win))
    if 23 in figures and len(data.u_t_ms):
        t_ms, u, fault = M.common_samples(data.u_t_ms, data.u_cmd[:, 0], data.truth_t_ms,
                                          data.truth_u_fault[:, 0])
        paths.append(F.u1_injection_figure(out, t_ms / 1000.0, u, fault, bound_n, marks, win))
    if 24 in figures:
        t_s, est, tru = _aligned(data, "f_hat_thrust", data.truth_u_fault[:, 0])
        paths.append(F.u1_compensation_figure(out, t_s, tru, est, data.comp_t_ms / 1000.0,
                                              data.comp_u_offset[:, 0], marks, win, bound_n))
    if p is None:
        rows.append(("§5.2 fatal fault: parking", "parks", "no parking happened", "see the run's report.md"))
        return rows, paths

    def s(x: float | None) -> str:
        return "–" if x is None else f"{x:.2f} s"

    det = summary.detection
    rows += [
        ("§5.2 fatal fault: onset", "130 s (fault window 130–135 s)", s(p.fault_onset_s),
         "12 N half-sine at 0.1 Hz: the paper gives no magnitude (errata §5)"),
        ("fault detected", "130 s", f"{s(p.detected_s)} (delay {det.delay_s:.2f} s)" if det and det.delay_s
         is not None else s(p.detected_s), "Thau residual, confirmation 0.1 s"),
        ("fault value passes the AFTC bound", "≈132 s (10 N)",
         f"{s(p.bound_exceeded_s)} (true fault > {bound_n:.2f} N)",
         f"bound capped at min(mg, T_max − mg) = {bound_n:.2f} N (errata §4.1)"),
        ("severity timeline", "AFTC, then parking",
         ", ".join(f"{x.value} {x.t_s:.2f} s" for x in summary.severity),
         "rated on the envelope of |f̂_T|, escalation after 0.1–0.3 s (shorter the further past the bound)"),
        ("hovering (freeze and hover)", "132 s", s(p.hover_s), "MAV_CMD_DO_SET_STANDARD_MODE(POSITION_HOLD)"),
        ("landing starts", "137 s", s(p.land_s), "after speeds/rates stay under thresholds for 1 s"),
        ("landing speed", "0.5 m/s", "–" if p.landing_speed_m_s is None else f"{p.landing_speed_m_s:.2f} m/s",
         f"mean descent rate, LAND + {M.LANDING_SPEED_AFTER_LAND_S:g} s to touchdown − "
         f"{M.LANDING_SPEED_BEFORE_TOUCHDOWN_S:g} s"),
        ("touchdown / speed at contact", "lands slowly", "–" if p.touchdown is None else
         f"{p.touchdown.t_s:.2f} s / {p.touchdown.speed_m_s:.2f} m/s",
         f"touchdown-speed requirement: ≤ {TOUCHDOWN_SPEED_MAX_M_S:g} m/s"),
        ("motors off", "after touchdown", f"disarm {s(p.disarm_s)}; armed at end: {summary.armed_at_end}; "
         f"PWM {', '.join(f'{x:.0f}' for x in summary.last_pwm_us)}", ""),
        ("crash", "none", "yes" if summary.crashed else "none", ""),
    ]
    return rows, paths


def reproduce(out: Path, figures: set[int], speedup: float, reuse: bool) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    needed = sorted({r for f in figures for r in FIGURE_RUNS[f]})
    t_start = time.perf_counter()
    traces: dict[str, Trace] = {}
    pairs: dict[str, tuple[PairData, Path]] = {}
    failures: list[str] = []
    for name in needed:
        spec = RUNS[name]
        try:
            if spec.kind == "offline":
                traces[name] = run_offline(name, spec, out, reuse)
            else:
                pairs[name] = run_pair_spec(name, spec, out, speedup, reuse)
        except ReproduceError as e:
            failures.append(str(e))
            print(f"  {e}", file=sys.stderr, flush=True)
    rows: list[Row] = []
    paths: list[Path] = []

    def have(*names: str) -> bool:
        return all(n in traces or n in pairs for n in names)

    def section(fig: int, fn: Callable[[], None]) -> None:
        if fig in figures and have(*FIGURE_RUNS[fig]):
            fn()

    # Figs. 6-7: scenario 1 estimate against the true fault.
    for fig, name, acc in ((6, "p_s1f1", "accuracy required: RMSE ≤ 0.4 N, lag ≤ 0.25 s, detection ≤ 0.6 s"),
                           (7, "p_s1f2", "accuracy required: RMSE ≤ 0.05 N, detection ≤ 1.3 s")):
        def fig_s1(fig: int = fig, name: str = name, acc: str = acc) -> None:
            data, sp = pairs[name]
            sm = summarize(data, sp)
            t_s, est, tru = _aligned(data, "f_hat_thrust", data.truth_u_fault[:, 0])
            zoom = (70.0, 100.0) if fig == 6 else None
            paths.append(F.estimate_figure(out, fig, t_s, est, tru, zoom_s=zoom))
            e, d = sm.thrust_estimate, sm.detection
            ours = "not scored"
            if e is not None and d is not None and d.delay_s is not None:
                ours = (f"RMSE {e.rmse:.3f} N, lag {e.lag_s:.3f} s, amplitude ratio "
                        f"{e.amplitude_ratio:.3f}; detected after {d.delay_s:.2f} s")
            rows.append((f"Fig. {fig}: f̂_T vs f_T ({RUNS[name].scenario})", "fast convergence, high accuracy",
                         ours,
                         f"{acc}; ωb = 10 rad/s Butterworth ATO, not the printed Γ/σ (errata §3)"))
        section(fig, fig_s1)

    def figs_8_11() -> None:
        free, faulty = traces["s1f2_free"], traces["s1f2"]
        from companion.model.vehicle import load_profile

        b = load_profile("pelican").thrust_coeff_n_s2
        if 8 in figures:
            paths.append(F.attitude_altitude_figure(out, free))
        if 9 in figures:
            paths.append(F.outputs_figure(out, free, faulty))
        if 10 in figures:
            paths.append(F.controller_outputs_figure(out, free, faulty))
        if 11 in figures:
            paths.append(F.motor_outputs_figure(out, free, faulty, b))
        m = faulty.window(75.0, 150.0)
        dz = float(np.max(np.abs(faulty.pos_m[m, 2] - free.pos_m[m, 2])))
        datt = float(np.max(np.abs(faulty.euler_rad[m] - free.euler_rad[m])))
        du = np.max(np.abs(faulty.u_cmd[m] - free.u_cmd[m]), axis=0)
        rows.append(("Figs. 9–11: fault f2 vs fault-free (offline)", "z and U_T change at 75 s; attitude and "
                     "its inputs stay normal; F1–F4 change alike by U/4",
                     f"max |Δz| {dz:.3f} m, max |Δ attitude| {datt:.2e} rad; max |ΔU_T| {du[0]:.2f} N, "
                     f"|ΔU_φ,θ,ψ| ≤ {float(np.max(du[1:])):.1e} N m",
                     "the paper's U_4 is our U_T (errata §2.1)"))
    if figures & {8, 9, 10, 11} and have("s1f2_free", "s1f2"):
        figs_8_11()

    def figs_12_13() -> None:
        data, sp = pairs["p_s2"]
        sm = summarize(data, sp)
        n = data.truth_rotor_offset.shape[1]
        tt = data.trace_t_s
        if 12 in figures:
            paths.append(F.rotor_estimates_figure(out, 12, tt, np.column_stack(
                [data.trace[f"f_hat_rotor{i + 1}_omega_sq"] for i in range(n)])))
        if 13 in figures:
            t_s, est, tru = _aligned(data, "f_hat_rotor2_omega_sq", data.truth_rotor_offset[:, 1])
            paths.append(F.estimate_figure(out, 13, t_s, est, tru, unit="rad²/s²", zoom_s=(70.0, 110.0),
                                           labels=("true ω² offset, rotor 2", "estimate, rotor 2")))
        iso, e = sm.isolation, sm.rotor_estimate
        if iso is not None and e is not None:
            others = max(p for i, p in enumerate(iso.peak_abs) if i != 1)
            rows.append(("Figs. 12–13: rotor 2 fault (eq. 46)",
                         "only F2 shows a sine of ≈2000; F1, F3, F4 ≈ 0",
                         f"isolated {list(iso.rotors)}; rotor 2 peak {iso.peak_abs[1]:.0f} rad²/s² (ratio "
                         f"{iso.peak_abs[1] / 2000.0:.3f}), others ≤ {others:.1f}; RMSE {e.rmse:.1f}, "
                         f"lag {e.lag_s:.3f} s", "isolation required: within 5 % of 2000, others < 1 %"))
    if figures & {12, 13} and have("p_s2"):
        figs_12_13()

    for fig, name, what, note in (
            (14, "p_noise_act", "actuator disturbance P = 1e-3", "bounds pelican_noisy (ωb = 3 rad/s, "
             "threshold from the disturbance); noise sample time 0.01 s (the paper gives none)"),
            (15, "p_noise_alt", "altitude noise P = 1e-4", "bounds pelican_noisy (ωb = 3 rad/s; "
             "accuracy required: RMSE ≤ 0.2 N)")):
        def fig_noise(fig: int = fig, name: str = name, what: str = what, note: str = note) -> None:
            data, sp = pairs[name]
            sm = summarize(data, sp)
            t_s, est, tru = _aligned(data, "f_hat_thrust", data.truth_u_fault[:, 0])
            paths.append(F.estimate_figure(out, fig, t_s, est, tru))
            e = sm.thrust_estimate
            rows.append((f"Fig. {fig}: f̂_T with {what}", "still tracks the fault",
                         "not scored" if e is None else f"RMSE {e.rmse:.3f} N, lag {e.lag_s:.3f} s, "
                         f"amplitude ratio {e.amplitude_ratio:.3f}; detections before onset "
                         f"{sm.detection.false_before_onset if sm.detection else '–'}", note))
        section(fig, fig_noise)

    def fig16() -> None:
        tr = traces["rect_free"]
        paths.append(F.trajectory_figure(out, 16, [F.flight_from_trace(tr, "normal controller")]))
        sc = _offline_tracking(tr, 0.0, 300.0)
        rows.append(("Fig. 16: rectangle, fault-free", "tracks the reference well",
                     f"RMS {sc.rms_m:.3f} m, peak {sc.peak_m:.3f} m (at {sc.peak_at_s:.0f} s)", "offline"))
    section(16, fig16)

    def figs_17_18() -> None:
        free, normal, pftc = traces["rect_free"], traces["slight_normal"], traces["slight_pftc"]
        data, sp = pairs["p_slight_aftc"]
        flights = [F.flight_from_trace(free, "fault-free"), F.flight_from_trace(normal, "normal"),
                   F.flight_from_trace(pftc, "PFTC"), _flight(data, sp, "AFTC (companion)")]
        if 17 in figures:
            paths.append(F.trajectory_figure(out, 17, flights))
        t0, t1 = _fault_window("rectangle_slight")
        if 18 in figures:
            paths.append(F.trajectory_figure(out, 18, flights, window_s=(t0 - 5.0, t1 + 10.0)))
        ref = scenario_reference_m(sp, data.truth_t_s)
        scores = [_offline_tracking(tr, t0, t1) for tr in (free, normal, pftc)]
        scores.append(M.tracking_error(data.truth_t_s, data.truth_pos_m, ref, t0, t1))
        names = ("fault-free", "normal", "PFTC", "AFTC")
        rows.append((f"Figs. 17–18: slight fault (2.5 N, {t0:.0f}–{t1:.0f} s), tracking during the fault",
                     "all track well; AFTC slightly better than PFTC",
                     "; ".join(f"{n} RMS {s.rms_m:.3f} / peak {s.peak_m:.3f} m" for n, s in zip(names, scores,
                                                                                            strict=True)),
                     "normal/PFTC offline; AFTC over UDP with compensation forced (--strategy aftc)"))
    if figures & {17, 18} and have(*FIGURE_RUNS[17]):
        figs_17_18()

    def fig19() -> None:
        normal, pftc = traces["serious_normal"], traces["serious_pftc"]
        paths.append(F.trajectory_figure(out, 19, [F.flight_from_trace(normal, "normal"),
                                                   F.flight_from_trace(pftc, "PFTC")]))
        t0, t1 = _fault_window("rectangle_serious")
        sn, sp_ = _offline_tracking(normal, t0, t1 + 10.0), _offline_tracking(pftc, t0, t1 + 10.0)
        rows.append((f"Fig. 19: serious fault (8 N, {t0:.0f}–{t1:.0f} s) without AFTC",
                     "lost control with normal and PFTC",
                     f"normal: peak {sn.peak_m:.2f} m, {_crash_text(normal)}; PFTC: peak {sp_.peak_m:.2f} m, "
                     f"{_crash_text(pftc)}", "offline; peak error over the fault + 10 s"))
    section(19, fig19)

    def fig20() -> None:
        data, sp = pairs["p_serious_auto"]
        sm = summarize(data, sp)
        paths.append(F.trajectory_figure(out, 20, [_flight(data, sp, "AFTC (companion)",
                                                           tuple(timeline_marks(sm)))]))
        t0, t1 = _fault_window("rectangle_serious")
        ref = scenario_reference_m(sp, data.truth_t_s)
        s = M.tracking_error(data.truth_t_s, data.truth_pos_m, ref, t0, t1 + 10.0)
        rows.append(("Fig. 20: serious fault with AFTC", "tracks well, some disturbance",
                     f"peak {s.peak_m:.2f} m, RMS {s.rms_m:.3f} m; severity "
                     f"{', '.join(f'{x.value} {x.t_s:.1f} s' for x in sm.severity)}; "
                     f"{'crash' if sm.crashed else 'no crash'}", "over UDP, severity decides (auto)"))
    section(20, fig20)

    if figures & {21, 22, 23, 24} and have("p_fatal"):
        data, sp = pairs["p_fatal"]
        sm = summarize(data, sp)
        r, p = fatal_section(data, sm, sp, out, figures)
        rows += r
        paths += p

    from companion.bounds import load_bounds
    from companion.model.vehicle import load_profile

    tb = load_bounds("pelican", load_profile("pelican")).severity.thrust_n  # what the pair runs rate with
    rows.append(("Table 1: tolerable |U_1 fault|", "normal ±3, PFTC ±6, AFTC ±10 N, beyond: parking",
                 f"the companion rates with ±{tb.na:.3g} / ±{tb.pfta:.3g} / ±{tb.afta:.3g} N "
                 "(Table 1 capped by the airframe)",
                 "the project's own bounds come from `python -m tools.sweep` (Table 1 for this airframe)"))
    return write_report(out, rows, paths, failures, figures, time.perf_counter() - t_start, speedup)


def _doc(out: Path, name: str) -> str:
    return os.path.relpath(REPO / "docs" / name, out.resolve())


def write_report(out: Path, rows: list[Row], paths: list[Path], failures: list[str], figures: set[int],
                 wall_s: float, speedup: float) -> Path:
    lines = ["# Reproduction of the paper's §5", "",
             f"Generated by `python -m tools.reproduce --out {out} "
             f"--figures {','.join(map(str, sorted(figures)))}` "
             f"in {wall_s:.0f} s wall (pair runs at speedup {speedup:g}; every number is on sim time). "
             "How to regenerate and what each figure shows: "
             f"[docs/reproduce.md]({_doc(out, 'reproduce.md')}). Where the paper is wrong or silent: "
             f"[docs/paper_errata.md]({_doc(out, 'paper_errata.md')}).", ""]
    if failures:
        lines += ["## Failed runs", ""] + [f"```\n{f}\n```" for f in failures] + [""]
    lines += ["## Our numbers beside the paper's", "",
              "| result | the paper | ours | note |", "|---|---|---|---|"]
    lines += ["| " + " | ".join(md_cell(x) for x in row) + " |" for row in rows]
    lines += ["", "## Figures", ""]
    for p in sorted(paths):
        num = int(p.stem[3:])
        lines += [f"**Fig. {num}** — {F.CAPTIONS[num]}", "", f"![Fig. {num}]({p.name})", ""]
    lines += ["Each pair run's own report (metrics, timelines, files) is in `runs/<name>/report.md`."]
    report = out / "report.md"
    report.write_text("\n".join(lines) + "\n")
    return report


def parse_figures(text: str | None) -> set[int]:
    if not text:
        return set(FIGURE_RUNS)
    figs: set[int] = set()
    for part in text.split(","):
        part = part.strip()
        if "-" in part:
            a, b = (int(x) for x in part.split("-", 1))
            figs.update(range(a, b + 1))
        elif part:
            figs.add(int(part))
    bad = figs - set(FIGURE_RUNS)
    if bad:
        raise ValueError(f"no figure {sorted(bad)} (the paper's §5 figures are 6–24)")
    return figs


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.reproduce", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("out/reproduce"), help="output directory")
    ap.add_argument("--figures", default=None, help="e.g. 6,7,21-24 (default: all of 6-24)")
    ap.add_argument("--speedup", type=float, default=20.0, help="pair runs' speedup (default 20)")
    ap.add_argument("--reuse", action="store_true", help="reuse runs already in --out")
    args = ap.parse_args(argv)
    try:
        figures = parse_figures(args.figures)
    except ValueError as e:
        ap.error(str(e))
    try:
        report = reproduce(args.out, figures, args.speedup, args.reuse)
    except KeyboardInterrupt:
        print(f"tools.reproduce: interrupted; runs so far are in {args.out / 'runs'}", file=sys.stderr)
        return 130
    print(f"tools.reproduce: report: {report}")
    text = report.read_text()
    return 1 if "## Failed runs" in text else 0


if __name__ == "__main__":
    raise SystemExit(main())
