"""Scores of a run against the simulator's truth: pure functions on arrays and event dicts.

Owns: detection delay, estimate RMSE / lag (cross-correlation) / amplitude ratio, isolation,
tracking RMS and peak error, severity and strategy timelines, the fault-parking timeline (fault,
detection, bound exceeded, hover, land, disarm, touchdown) and the touchdown speed.
Must not touch: files, sockets, clocks, plotting. Inputs are sim-time stamps (s or ms, as named),
model-frame (NWU, z up) arrays and the companion's event dicts (``docs/companion.md``); nothing
here looks at wall time, so no result depends on ``--speedup``.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from sitl.units import MS_PER_S

#: body height above which the vehicle counts as airborne [m] (the SITL's ground is z = 0)
GROUND_M = 0.01
#: fewest samples a lag or an estimate score is computed from (the lag's parabola needs 3)
MIN_SAMPLES = 3
#: the landing speed is the mean descent from this long after LAND (the descent has settled) ...
LANDING_SPEED_AFTER_LAND_S = 2.0
#: ... to this long before touchdown (the ground effect and contact are left out)
LANDING_SPEED_BEFORE_TOUCHDOWN_S = 0.5


class MetricsError(ValueError):
    """Inputs that cannot be scored (mismatched shapes, an empty window)."""


def _as_1d(name: str, x: Any) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.ndim != 1:
        raise MetricsError(f"{name}: need a 1-d array, got shape {a.shape}")
    return a


def _same_len(**arrays: np.ndarray) -> None:
    lens = {k: len(v) for k, v in arrays.items()}
    if len(set(lens.values())) > 1:
        raise MetricsError(f"lengths differ: {lens}")


# -- time alignment ------------------------------------------------------------------------------
def common_samples(t_a_ms: Any, a: Any, t_b_ms: Any, b: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rows of ``a`` and ``b`` at the stamps both have (integer ms: one telemetry frame, one stamp).

    Returns (t_ms, a_rows, b_rows), sorted by time. Matching on the stamp, not on arrival order,
    is what makes a score independent of link timing.
    """
    ta = np.asarray(t_a_ms, dtype=np.int64)
    tb = np.asarray(t_b_ms, dtype=np.int64)
    av, bv = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if len(ta) != len(av) or len(tb) != len(bv):
        raise MetricsError("each series needs one stamp per row")
    t, ia, ib = np.intersect1d(ta, tb, assume_unique=False, return_indices=True)
    return t, av[ia], bv[ib]


def window_mask(t_s: Any, t0_s: float, t1_s: float) -> np.ndarray:
    t = np.asarray(t_s, dtype=float)
    return (t >= t0_s) & (t < t1_s)


# -- estimation --------------------------------------------------------------------------------
def rmse(est: Any, truth: Any) -> float:
    e, t = _as_1d("est", est), _as_1d("truth", truth)
    _same_len(est=e, truth=t)
    if len(e) == 0:
        raise MetricsError("rmse of an empty window")
    return float(np.sqrt(np.mean((e - t) ** 2)))


def lag_xcorr_s(t_s: Any, est: Any, truth: Any, max_lag_s: float = 1.0) -> float:
    """How far ``est`` trails ``truth`` [s] (positive = behind): the peak of their cross-correlation.

    Both are de-meaned; the search covers ±max_lag_s on the (uniform) sample grid and the peak is
    refined by a parabola through its neighbours, so the lag resolves below one sample.
    """
    t, e, tr = _as_1d("t_s", t_s), _as_1d("est", est), _as_1d("truth", truth)
    _same_len(t_s=t, est=e, truth=tr)
    if len(t) < MIN_SAMPLES:
        raise MetricsError(f"lag needs at least {MIN_SAMPLES} samples")
    dt = float(np.median(np.diff(t)))
    if dt <= 0.0:
        raise MetricsError("time must increase")
    kmax = max(1, min(int(round(max_lag_s / dt)), len(t) - MIN_SAMPLES))
    lags = np.arange(-kmax, kmax + 1)
    # c[k] = Pearson correlation of est[i + k] with truth[i] over their overlap: an estimate that is
    # the truth delayed by k samples gives exactly 1 there. Normalising each overlap (rather than
    # one mean over the window) keeps a window that is not a whole number of periods from biasing it.
    c = np.array([_pearson(e[k:], tr[: len(tr) - k]) if k >= 0 else _pearson(e[:k], tr[-k:]) for k in lags])
    j = int(np.argmax(c))
    frac = 0.0
    if 0 < j < len(c) - 1:
        den = c[j - 1] - 2.0 * c[j] + c[j + 1]
        if den < 0.0:
            frac = 0.5 * (c[j - 1] - c[j + 1]) / den
    return float((lags[j] + frac) * dt)


def _pearson(a: np.ndarray, b: np.ndarray) -> float:
    a = a - a.mean()
    b = b - b.mean()
    den = float(np.sqrt(np.dot(a, a) * np.dot(b, b)))
    return float(np.dot(a, b) / den) if den > 0.0 else 0.0


def amplitude_ratio(est: Any, truth: Any) -> float:
    """RMS of the de-meaned estimate over that of the truth (= amplitude ratio for a sine)."""
    e, t = _as_1d("est", est), _as_1d("truth", truth)
    _same_len(est=e, truth=t)
    st = float(np.std(t))
    if st == 0.0:
        raise MetricsError("amplitude ratio of a constant truth")
    return float(np.std(e) / st)


@dataclass(frozen=True)
class EstimateScore:
    rmse: float
    lag_s: float
    amplitude_ratio: float
    n_samples: int
    t0_s: float
    t1_s: float


def score_estimate(t_s: Any, est: Any, truth: Any, t0_s: float, t1_s: float,
                   max_lag_s: float = 1.0) -> EstimateScore:
    """RMSE, lag and amplitude ratio of an estimate over [t0_s, t1_s)."""
    t, e, tr = _as_1d("t_s", t_s), _as_1d("est", est), _as_1d("truth", truth)
    _same_len(t_s=t, est=e, truth=tr)
    m = window_mask(t, t0_s, t1_s)
    if m.sum() < MIN_SAMPLES:
        raise MetricsError(f"fewer than {MIN_SAMPLES} samples in [{t0_s}, {t1_s})")
    tw, ew, trw = t[m], e[m], tr[m]
    try:
        ratio = amplitude_ratio(ew, trw)
    except MetricsError:
        ratio = float("nan")
    return EstimateScore(rmse(ew, trw), lag_xcorr_s(tw, ew, trw, max_lag_s), ratio, int(m.sum()), t0_s, t1_s)


# -- detection and isolation -------------------------------------------------------------------
def event_times_s(events: Iterable[Mapping[str, Any]], kind: str, **match: Any) -> list[float]:
    """Autopilot times [s] of the events of one type whose fields equal ``match``."""
    return [float(e["t_boot_ms"]) / MS_PER_S for e in events
            if e.get("type") == kind and all(e.get(k) == v for k, v in match.items())]


@dataclass(frozen=True)
class DetectionScore:
    onset_s: float
    first_s: float | None  # first detection at or after the onset
    delay_s: float | None
    false_before_onset: int  # detections before the onset (false alarms)


def detection_delay(detection_times_s: Sequence[float], onset_s: float) -> DetectionScore:
    ts = sorted(float(t) for t in detection_times_s)
    after = [t for t in ts if t >= onset_s]
    first = after[0] if after else None
    return DetectionScore(onset_s, first, None if first is None else first - onset_s,
                          sum(1 for t in ts if t < onset_s))


@dataclass(frozen=True)
class IsolationScore:
    rotors: tuple[int, ...]  # every rotor named by an isolation event, in order of first report
    first_rotor: int | None
    first_s: float | None
    magnitude: float | None  # the last reported magnitude of the first rotor
    peak_abs: tuple[float, ...]  # per rotor, peak |estimated ω² offset| in the window

    def correct(self, true_rotor: int) -> bool:
        return self.rotors == (true_rotor,)


def isolation(events: Iterable[Mapping[str, Any]], rotor_estimates: Any,
              after_s: float = 0.0) -> IsolationScore:
    """Which rotor the companion isolated (events after ``after_s``) and each rotor's peak estimate.

    ``rotor_estimates`` is (N, n) over the window to rate (the caller picks the window).
    """
    evs = [e for e in events if e.get("type") == "isolation" and float(e["t_boot_ms"]) / MS_PER_S >= after_s]
    order: list[int] = []
    for e in evs:
        r = int(e["rotor"])
        if r not in order:
            order.append(r)
    first = int(evs[0]["rotor"]) if evs else None
    mags = [float(e["magnitude"]) for e in evs if first is not None and int(e["rotor"]) == first]
    est = np.asarray(rotor_estimates, dtype=float)
    peak = tuple(float(x) for x in np.nanmax(np.abs(est), axis=0)) if est.size else ()
    return IsolationScore(tuple(order), first, float(evs[0]["t_boot_ms"]) / MS_PER_S if evs else None,
                          mags[-1] if mags else None, peak)


# -- tracking ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class TrackingScore:
    rms_m: float
    peak_m: float
    peak_at_s: float
    t0_s: float
    t1_s: float


def tracking_error(t_s: Any, pos_m: Any, ref_m: Any, t0_s: float = -np.inf, t1_s: float = np.inf,
                   axes: tuple[int, ...] = (0, 1, 2)) -> TrackingScore:
    """RMS and peak of the distance between position and reference over [t0_s, t1_s)."""
    t = _as_1d("t_s", t_s)
    p, r = np.asarray(pos_m, dtype=float), np.asarray(ref_m, dtype=float)
    if p.shape != r.shape or p.ndim != 2 or len(p) != len(t):
        raise MetricsError(f"pos {p.shape}, ref {r.shape}, t {t.shape} do not match")
    m = window_mask(t, t0_s, t1_s)
    if not m.any():
        raise MetricsError(f"no samples in [{t0_s}, {t1_s})")
    d = np.linalg.norm((p[m] - r[m])[:, list(axes)], axis=1)
    k = int(np.argmax(d))
    return TrackingScore(float(np.sqrt(np.mean(d ** 2))), float(d[k]), float(t[m][k]),
                         float(t[m][0]), float(t[m][-1]))


# -- timelines ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class Step:
    t_s: float
    value: str
    detail: str = ""


def severity_timeline(events: Iterable[Mapping[str, Any]]) -> list[Step]:
    return [Step(float(e["t_boot_ms"]) / MS_PER_S, str(e["level"]), str(e.get("channel", "")))
            for e in events if e.get("type") == "severity"]


def strategy_timeline(events: Iterable[Mapping[str, Any]]) -> list[Step]:
    return [Step(float(e["t_boot_ms"]) / MS_PER_S, str(e["strategy"])) for e in events
            if e.get("type") == "strategy"]


def first_crossing_s(t_s: Any, x: Any, threshold: float, after_s: float = -np.inf) -> float | None:
    """First time |x| exceeds ``threshold`` at or after ``after_s``."""
    t, v = _as_1d("t_s", t_s), _as_1d("x", x)
    _same_len(t_s=t, x=v)
    idx = np.flatnonzero((np.abs(v) > threshold) & (t >= after_s))
    return float(t[idx[0]]) if len(idx) else None


@dataclass(frozen=True)
class Touchdown:
    t_s: float
    speed_m_s: float  # vertical speed at the last airborne sample (the ground zeroes it on contact)


def touchdown(t_s: Any, z_m: Any, vz_m_s: Any, after_s: float = -np.inf,
              ground_m: float = GROUND_M) -> Touchdown | None:
    """The first ground contact after having been airborne (z up)."""
    t, z, vz = _as_1d("t_s", t_s), _as_1d("z_m", z_m), _as_1d("vz_m_s", vz_m_s)
    _same_len(t_s=t, z_m=z, vz_m_s=vz)
    air = (z > ground_m) & (t >= after_s)
    if not air.any():
        return None
    i0 = int(np.flatnonzero(air)[0])
    down = np.flatnonzero(z[i0:] <= ground_m)
    if not len(down):
        return None
    k = i0 + int(down[0])
    return Touchdown(float(t[k]), float(abs(vz[k - 1])))


def mean_descent_speed_m_s(t_s: Any, vz_m_s: Any, t0_s: float, t1_s: float) -> float | None:
    """Mean −vz over [t0_s, t1_s) (the landing speed, z up)."""
    t, vz = _as_1d("t_s", t_s), _as_1d("vz_m_s", vz_m_s)
    m = window_mask(t, t0_s, t1_s)
    return float(-np.mean(vz[m])) if m.any() else None


@dataclass(frozen=True)
class ParkingTimeline:
    fault_onset_s: float | None  # the true fault becomes non-zero
    detected_s: float | None  # first detection at or after the onset
    bound_exceeded_s: float | None  # the true fault passes the parking bound
    parking_s: float | None  # severity PARKING
    hover_s: float | None  # parking phase HOLD
    land_s: float | None  # parking phase LAND
    disarm_s: float | None  # parking phase DISARM
    done_s: float | None
    touchdown: Touchdown | None
    #: mean descent speed, LAND + LANDING_SPEED_AFTER_LAND_S to touchdown − LANDING_SPEED_BEFORE_TOUCHDOWN_S
    landing_speed_m_s: float | None
    crashed: bool


def parking_timeline(events: Sequence[Mapping[str, Any]], t_s: Any, z_m: Any, vz_m_s: Any,
                     fault_thrust_n: Any, bound_n: float, crashed: Any = None,
                     fault_eps_n: float = 1e-6) -> ParkingTimeline:
    """The §5.2 fault-parking sequence, from the companion's events and the simulator's truth."""
    t = _as_1d("t_s", t_s)
    onset = first_crossing_s(t, fault_thrust_n, fault_eps_n)
    det = detection_delay(event_times_s(events, "detection"), onset if onset is not None else 0.0).first_s

    def first(kind: str, **match: Any) -> float | None:
        ts = event_times_s(events, kind, **match)
        return ts[0] if ts else None

    land = first("parking", phase="LAND")
    td = touchdown(t, z_m, vz_m_s, after_s=land if land is not None else -np.inf)
    speed = None
    if land is not None and td is not None:
        t0_s, t1_s = land + LANDING_SPEED_AFTER_LAND_S, td.t_s - LANDING_SPEED_BEFORE_TOUCHDOWN_S
        if t1_s > t0_s:
            speed = mean_descent_speed_m_s(t, vz_m_s, t0_s, t1_s)
    return ParkingTimeline(
        fault_onset_s=onset, detected_s=det,
        bound_exceeded_s=first_crossing_s(t, fault_thrust_n, bound_n),
        parking_s=first("severity", level="PARKING"), hover_s=first("parking", phase="HOLD"),
        land_s=land, disarm_s=first("parking", phase="DISARM"), done_s=first("parking", phase="DONE"),
        touchdown=td, landing_speed_m_s=speed,
        crashed=bool(np.any(np.asarray(crashed, dtype=bool))) if crashed is not None else False)
