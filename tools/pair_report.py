"""The report of a pair run: its scores, a markdown table of them, and ``DIR/report.md`` with figures.

Owns: scoring a run's :class:`~tools.pair_records.PairData` against the scenario (through
:mod:`tools.metrics`, which owns the math), the rows and cells of the markdown table, and writing
the report (figures drawn by :mod:`tools.figures`). Every time is the autopilot's ``time_boot_ms``.
Must not touch: processes, the records' reading, the metrics' math or the drawing.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sitl.units import MS_PER_S
from tools.pair_processes import PairRun
from tools.pair_records import PairData, read_pair

#: a true fault (N, N m or rad²/s²) smaller than this is no fault: the simulator's zero is exact
FAULT_PRESENT = 1e-6
#: left out of the estimate RMSE after the onset: the observer converging, which the lag scores
SETTLE_S = 2.0
#: ... but never more than this share of a short fault
SETTLE_FRACTION_MAX = 0.25
#: rotor isolation is read from this long after the onset on (the estimate has settled)
ISOLATION_AFTER_ONSET_S = 5.0
#: windows end this much after their last time so that the sample stamped there is in
WINDOW_END_PAD_S = 1e-3


def scenario_reference_m(scenario_path: Path, t_s: np.ndarray) -> np.ndarray:
    """The scenario's reference position (NWU) at each time (what the SITL tracks unless told otherwise)."""
    from sitl.scenario import load_scenario

    traj = load_scenario(scenario_path).trajectory.build()
    return np.array([traj.at(float(t)).pos_m for t in t_s]).reshape(-1, 3)


@dataclass
class PairSummary:
    """The scores of one pair run (see :mod:`tools.metrics`); ``None`` where it does not apply."""

    samples: int | None
    dropped: dict[str, int]
    fault_onset_s: float | None
    fault_end_s: float | None
    detection: Any  # metrics.DetectionScore | None
    thrust_estimate: Any  # metrics.EstimateScore | None
    rotor_estimate: Any  # metrics.EstimateScore | None (the true faulty rotor)
    faulty_rotor: int | None
    isolation: Any  # metrics.IsolationScore | None
    tracking: Any  # metrics.TrackingScore | None (until parking)
    tracking_fault: Any  # metrics.TrackingScore | None (during the fault window)
    severity: list[Any]
    strategy: list[Any]
    parking: Any  # metrics.ParkingTimeline | None
    crashed: bool
    armed_at_end: bool | None
    last_pwm_us: tuple[float, ...]
    notes: list[str] = field(default_factory=list)


def _try(notes: list[str], what: str, fn: Callable[[], Any]) -> Any:
    from tools.metrics import MetricsError

    try:
        return fn()
    except (MetricsError, IndexError, KeyError) as e:
        notes.append(f"{what}: not scored ({e})")
        return None


def summarize(data: PairData, scenario_path: Path, parking_bound_n: float | None = None,
              settle_s: float = SETTLE_S) -> PairSummary:
    """Score a run. ``settle_s`` after the onset is left out of the estimate RMSE (the observer's
    convergence is scored by the lag, not the RMSE); ``parking_bound_n`` defaults to the flown
    airframe's (``PairData.parking_bound_n``)."""
    from tools import metrics as M

    if parking_bound_n is None:
        parking_bound_n = data.parking_bound_n

    notes: list[str] = []
    t = data.truth_t_s
    fault_any = np.any(np.abs(data.truth_u_fault) > FAULT_PRESENT, axis=1)
    if data.truth_rotor_offset.size:
        fault_any |= np.any(np.abs(data.truth_rotor_offset) > FAULT_PRESENT, axis=1)
    onset = float(t[fault_any][0]) if fault_any.any() else None
    end = float(t[fault_any][-1]) if fault_any.any() else None
    stop = next((e for e in reversed(data.events) if e.get("type") == "stop"), None)
    detection = M.detection_delay(M.event_times_s(data.events, "detection"), onset if onset is not None
                                  else float("inf"))
    hover = next(iter(M.event_times_s(data.events, "parking", phase="HOLD")), None)
    # Score the estimate while the fault lasts, leaving out the first settle_s (a quarter of a
    # short fault at most); not cut at parking: compensation, hence estimation, stays on.
    score_end = end if end is not None else 0.0
    if onset is not None and end is not None:
        settle_s = min(settle_s, SETTLE_FRACTION_MAX * (end - onset))

    thrust = rotor = iso = None
    faulty_rotor = None
    if onset is not None and len(data.trace.get("t_boot_ms", ())):
        tm, est, tru = M.common_samples(data.trace["t_boot_ms"], data.trace["f_hat_thrust"],
                                        data.truth_t_ms, data.truth_u_fault[:, 0])
        if np.any(np.abs(tru) > FAULT_PRESENT):
            thrust = _try(notes, "thrust estimate", lambda: M.score_estimate(
                tm / MS_PER_S, est, tru, onset + settle_s, score_end + WINDOW_END_PAD_S))
        peak = np.max(np.abs(data.truth_rotor_offset), axis=0) if data.truth_rotor_offset.size else []
        if len(peak) and np.max(peak) > FAULT_PRESENT:
            faulty_rotor = int(np.argmax(peak)) + 1
            col = f"f_hat_rotor{faulty_rotor}_omega_sq"
            tm, est, tru = M.common_samples(data.trace["t_boot_ms"], data.trace[col], data.truth_t_ms,
                                            data.truth_rotor_offset[:, faulty_rotor - 1])
            rotor = _try(notes, "rotor estimate", lambda: M.score_estimate(
                tm / MS_PER_S, est, tru, onset + settle_s, score_end + WINDOW_END_PAD_S))
            n = data.truth_rotor_offset.shape[1]
            cols = np.column_stack([data.trace[f"f_hat_rotor{i + 1}_omega_sq"] for i in range(n)])
            m = M.window_mask(data.trace_t_s, onset + ISOLATION_AFTER_ONSET_S, score_end + WINDOW_END_PAD_S)
            iso = M.isolation(data.events, cols[m], after_s=onset)
    ref = scenario_reference_m(scenario_path, t) if len(t) else np.zeros((0, 3))
    track_end = hover if hover is not None else np.inf
    tracking = _try(notes, "tracking", lambda: M.tracking_error(t, data.truth_pos_m, ref, -np.inf, track_end))
    tracking_fault = None
    if onset is not None and end is not None:
        tracking_fault = _try(notes, "tracking during the fault", lambda: M.tracking_error(
            t, data.truth_pos_m, ref, onset, min(end, track_end) + WINDOW_END_PAD_S))
    parking = None
    if data.of_type("parking") or any(e.get("level") == "PARKING" for e in data.of_type("severity")):
        parking = M.parking_timeline(data.events, t, data.truth_pos_m[:, 2], data.truth_vel_m_s[:, 2],
                                     data.truth_u_fault[:, 0], parking_bound_n, data.truth_crashed)
    crashed = bool(np.any(data.truth_crashed)) or any(
        str(e.get("text", "")).startswith("Crash") for e in data.of_type("statustext"))
    return PairSummary(
        samples=None if stop is None else int(stop.get("samples", 0)),
        dropped={} if stop is None else dict(stop.get("dropped", {})),
        fault_onset_s=onset, fault_end_s=end, detection=detection, thrust_estimate=thrust,
        rotor_estimate=rotor, faulty_rotor=faulty_rotor, isolation=iso, tracking=tracking,
        tracking_fault=tracking_fault, severity=M.severity_timeline(data.events),
        strategy=M.strategy_timeline(data.events), parking=parking, crashed=crashed,
        armed_at_end=data.armed_at_end, last_pwm_us=data.last_pwm_us, notes=notes)


def timeline_marks(s: PairSummary) -> list[tuple[float, str]]:
    """Times worth a vertical line on a plot: onset, detection, severity changes, parking phases."""
    marks: list[tuple[float, str]] = []
    if s.fault_onset_s is not None:
        marks.append((s.fault_onset_s, "fault"))
    if s.detection is not None and s.detection.first_s is not None:
        marks.append((s.detection.first_s, "detected"))
    p = s.parking
    if p is not None:
        for t, name in ((p.hover_s, "hover"), (p.land_s, "land"),
                        (None if p.touchdown is None else p.touchdown.t_s, "touchdown")):
            if t is not None:
                marks.append((t, name))
    return marks


def _f(x: float | None, fmt: str = ".2f", unit: str = "") -> str:
    if x is None or (isinstance(x, float) and not np.isfinite(x)):
        return "–"
    return f"{x:{fmt}}{unit}"


def summary_rows(s: PairSummary) -> list[tuple[str, str]]:
    """(metric, value) rows for a markdown table."""
    rows: list[tuple[str, str]] = []
    rows.append(("samples received / dropped", f"{s.samples if s.samples is not None else '–'} / "
                 f"{sum(s.dropped.values()) if s.dropped else 0}"))
    rows.append(("fault (true) onset – end",
                 f"{_f(s.fault_onset_s, '.2f', ' s')} – {_f(s.fault_end_s, '.2f', ' s')}"))
    d = s.detection
    if d is not None:
        rows.append(("first detection / delay",
                     f"{_f(d.first_s, '.2f', ' s')} / {_f(d.delay_s, '.2f', ' s')}"))
        rows.append(("detections before the onset", str(d.false_before_onset)))
    for name, e in (("f̂_T", s.thrust_estimate), (f"f̂ rotor {s.faulty_rotor}", s.rotor_estimate)):
        if e is not None:
            rows.append((f"{name} RMSE / lag / amplitude ratio ({e.t0_s:.0f}–{e.t1_s:.0f} s)",
                         f"{e.rmse:.4g} / {e.lag_s:.3f} s / {e.amplitude_ratio:.3f}"))
    if s.isolation is not None:
        i = s.isolation
        peaks = ", ".join(f"{p:.0f}" for p in i.peak_abs)
        rows.append(("isolated rotor(s) / first at",
                     f"{list(i.rotors) or 'none'} / {_f(i.first_s, '.2f', ' s')}"))
        rows.append(("peak |f̂| per rotor [rad²/s²]", peaks))
    if s.tracking is not None:
        tr = s.tracking
        rows.append(("tracking RMS / peak (until parking)",
                     f"{tr.rms_m:.3f} m / {tr.peak_m:.3f} m at {tr.peak_at_s:.1f} s"))
    if s.tracking_fault is not None:
        rows.append(("tracking RMS / peak during the fault", f"{s.tracking_fault.rms_m:.3f} m / "
                     f"{s.tracking_fault.peak_m:.3f} m"))
    rows.append(("severity timeline",
                 ", ".join(f"{x.value}@{x.t_s:.2f}s" for x in s.severity) or "NA throughout"))
    rows.append(("strategy timeline", ", ".join(f"{x.value}@{x.t_s:.2f}s" for x in s.strategy) or "none"))
    p = s.parking
    if p is not None:
        rows.append(("true fault passes the parking bound", _f(p.bound_exceeded_s, ".2f", " s")))
        rows.append(("PARKING / hover / land / disarm", " / ".join(
            _f(x, ".2f", " s") for x in (p.parking_s, p.hover_s, p.land_s, p.disarm_s))))
        rows.append(("touchdown / speed", "–" if p.touchdown is None else
                     f"{p.touchdown.t_s:.2f} s / {p.touchdown.speed_m_s:.2f} m/s"))
        rows.append(("mean landing speed", _f(p.landing_speed_m_s, ".2f", " m/s")))
    rows.append(("crash", "yes" if s.crashed else "no"))
    rows.append(("armed at the end / last motor PWM", f"{s.armed_at_end} / "
                 f"{', '.join(f'{x:.0f}' for x in s.last_pwm_us) or '–'}"))
    return rows


#: the proxy counters a report shows, in this order
CHAOS_ROWS = ("received", "forwarded", "dropped", "dropped_loss", "dropped_outage", "dropped_overflow",
              "dropped_no_peer", "duplicated", "reordered", "max_queue", "send_errors")


def chaos_rows(stats: dict[str, dict[str, int]]) -> list[tuple[str, str]]:
    """(counter, "forward / reverse") rows of the chaos proxy's counts (forward: SITL → companion)."""
    fw, rv = stats.get("forward", {}), stats.get("reverse", {})
    return [(name, f"{fw.get(name, 0)} / {rv.get(name, 0)}") for name in CHAOS_ROWS]


def md_cell(text: str) -> str:
    """A table cell: a bare | (as in |f̂|) would end the cell."""
    return text.replace("|", "\\|")


def markdown_table(rows: list[tuple[str, str]], head: tuple[str, str] = ("metric", "value")) -> str:
    lines = [f"| {head[0]} | {head[1]} |", "|---|---|"]
    lines += [f"| {md_cell(a)} | {md_cell(b)} |" for a, b in rows]
    return "\n".join(lines)


def write_pair_report(run: PairRun) -> Path:
    """``DIR/report.md`` (+ figures) for one pair run; for a failed run, the failure and what was kept."""
    from tools.figures import pair_figures

    cfg = run.config
    out = cfg.out
    lines = [f"# Pair run: {cfg.scenario} (strategy {cfg.strategy.value})", "",
             f"SITL (`python -m sitl serve --truth`) and companion (`python -m companion`) as two processes "
             f"over UDP on 127.0.0.1:{run.port}, speedup {cfg.speedup:g}, {run.duration_s:g} s of sim time "
             f"in {run.wall_s:.1f} s wall. Every time below is the autopilot's `time_boot_ms`.", ""]
    if cfg.signing_key is not None:
        lines += ["The link is MAVLink 2 signed both ways (`--signing-key`).", ""]
    if run.chaos_stats is not None:
        lines += [f"Link impaired by `tools.chaos` (SPEC `{cfg.chaos}` in sim time; applied on the wall "
                  f"clock as `{run.chaos_spec}`):", "",
                  markdown_table(chaos_rows(run.chaos_stats), ("counter", "SITL → companion / back")), ""]
    if run.error is not None:
        lines += ["## FAILED", "", "```", str(run.error), "```", "",
                  f"Exit codes: sitl {run.sitl_rc}, companion {run.companion_rc}. What was recorded up to "
                  "the failure is kept below and in the files.", ""]
    try:
        data = read_pair(out, cfg.vehicle)
        s = summarize(data, run.scenario_path)
    except (OSError, ValueError, IndexError) as e:
        lines += [f"Records could not be read: {e}", ""]
        data, s = None, None
    if data is not None and s is not None:
        lines += ["## Metrics", "", markdown_table(summary_rows(s)), ""]
        lines += [f"- {n}" for n in s.notes]
        ref = scenario_reference_m(run.scenario_path, data.truth_t_s)
        figs = pair_figures(out, data, ref, timeline_marks(s), cfg.scenario)
        if figs:
            lines += ["", "## Figures", ""] + [f"![{p.stem}]({p.name})" for p in figs]
    lines += ["", "## Files", ""] + [f"- `{k}`: `{Path(v).name}`" for k, v in run.files.items()]
    report = out / "report.md"
    report.write_text("\n".join(lines) + "\n")
    return report


__all__ = ["PairSummary", "chaos_rows", "markdown_table", "md_cell", "scenario_reference_m", "summarize",
           "summary_rows", "timeline_marks", "write_pair_report"]
