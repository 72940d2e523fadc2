"""The paper's figures 6–24 as PNG (matplotlib, Agg), drawn from runs already made.

Owns: how each figure looks (panels, labels, the paper's numbering and captions). The PNGs are
written by :func:`sitl.png_figure.save_png` (one drawing pass, each legend searched once). Must
not touch: running anything or scoring it — callers pass arrays in model frames (NWU,
z up) on sim time: an offline :class:`sitl.trace.Trace`, or a pair run's
:class:`tools.pair_records.PairData` with the scenario's reference. Which runs feed which figure is
:mod:`tools.reproduce`'s business.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from sitl.png_figure import new_figure, save_png

if TYPE_CHECKING:
    from sitl.trace import Trace
    from tools.pair_records import PairData

#: the paper's captions, by figure number
CAPTIONS: dict[int, str] = {
    6: "Fault estimation for f1 = 1/5 Hz",
    7: "Fault estimation for f2 = 1/50 Hz",
    8: "Fault-free control trajectory of attitude and altitude",
    9: "System outputs, fault-free vs time-varying fault f2 = 1/50 Hz",
    10: "Controller outputs, fault-free vs fault f2 = 1/50 Hz",
    11: "Motor outputs, fault-free vs fault f2 = 1/50 Hz",
    12: "FE residuals (estimated ω² offsets) for four rotors",
    13: "Rotor 2: fault estimate vs the fault offset signal",
    14: "Fault estimation subject to actuator disturbance",
    15: "Fault estimation subject to altitude sensor noise",
    16: "Control trajectory in a fault-free case",
    17: "Different FTC instances in a slight fault case",
    18: "Fig. 17 during the fault period (slight fault)",
    19: "Trajectory in a serious fault case without AFTC",
    20: "Trajectory in a serious fault case with AFTC",
    21: "Fault parking when AFTC lost control",
    22: "Altitude status during fault parking",
    23: "Effect on U_1 from fault injection",
    24: "Effect on U_1 from fault compensation",
}


@dataclass(frozen=True)
class Flight:
    """One flown path for the trajectory figures: time, position, reference (NWU) and a label."""

    label: str
    t_s: np.ndarray
    pos_m: np.ndarray
    ref_m: np.ndarray
    marks: tuple[tuple[float, str], ...] = ()  # (t_s, text) to mark on the path


def flight_from_trace(tr: Trace, label: str) -> Flight:
    return Flight(label, tr.time_s, tr.pos_m, tr.reference_pos_m)


#: resolution of the PNGs [dots per inch]
SAVE_DPI = 110


def _figure(figsize_in: tuple[float, float]) -> Any:
    return new_figure(figsize_in, SAVE_DPI)


def _save(fig: Any, out: Path, number: int) -> Path:
    return _save_titled(fig, out / f"fig{number:02d}.png", f"Fig. {number}: {CAPTIONS[number]}")


def _save_titled(fig: Any, path: Path, title: str) -> Path:
    fig.suptitle(title, fontsize=11)
    path.parent.mkdir(parents=True, exist_ok=True)
    return save_png(fig, path)


def _vlines(ax: Any, marks: Sequence[tuple[float, str]]) -> None:
    for t, text in marks:
        ax.axvline(t, color="0.5", ls=":", lw=0.8)
        ax.annotate(text, (t, 1.0), xycoords=("data", "axes fraction"), rotation=90, va="top", ha="right",
                    fontsize=7, color="0.3")


# -- estimates -----------------------------------------------------------------------------------
def estimate_figure(out: Path, number: int, t_s: np.ndarray, est: np.ndarray, truth: np.ndarray,
                    unit: str = "N", zoom_s: tuple[float, float] | None = None,
                    labels: tuple[str, str] = ("true fault f_T", "estimate f̂_T (ATO)")) -> Path:
    """Estimate vs truth over the whole run, and a zoom (e.g. a few periods after the onset)."""
    rows = 2 if zoom_s is not None else 1
    fig = _figure((8, 3.0 * rows))
    axes = fig.subplots(rows, 1, squeeze=False)
    spans = [(float(t_s[0]), float(t_s[-1]))] + ([zoom_s] if zoom_s is not None else [])
    for ax, (a, b) in zip(axes[:, 0], spans, strict=True):
        m = (t_s >= a) & (t_s <= b)
        ax.plot(t_s[m], truth[m], "k-", lw=1.4, label=labels[0])
        ax.plot(t_s[m], est[m], "r--", lw=1.0, label=labels[1])
        ax.set_xlabel("t [s]")
        ax.set_ylabel(f"[{unit}]")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper left", fontsize=8)
    return _save(fig, out, number)


def rotor_estimates_figure(out: Path, number: int, t_s: np.ndarray, rotor_est: np.ndarray) -> Path:
    """Fig. 12: the four rotors' estimated ω² offsets, one panel each."""
    n = rotor_est.shape[1]
    fig = _figure((8, 1.8 * n))
    axes = fig.subplots(n, 1, sharex=True, squeeze=False)
    for i in range(n):
        ax = axes[i, 0]
        ax.plot(t_s, rotor_est[:, i], lw=0.9)
        ax.set_ylabel(f"F{i + 1} [rad²/s²]")
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("t [s]")
    return _save(fig, out, number)


# -- offline comparisons (Figs. 8-11) -------------------------------------------------------------
def attitude_altitude_figure(out: Path, tr: Trace, number: int = 8) -> Path:
    fig = _figure((8, 7))
    axes = fig.subplots(4, 1, sharex=True)
    names = ("φ [rad]", "θ [rad]", "ψ [rad]")
    for k in range(3):
        axes[k].plot(tr.time_s, tr.euler_rad[:, k], lw=0.9)
        axes[k].set_ylabel(names[k])
    axes[3].plot(tr.time_s, tr.pos_m[:, 2], lw=0.9, label="z")
    axes[3].plot(tr.time_s, tr.reference_pos_m[:, 2], "k:", lw=0.9, label="reference")
    axes[3].set_ylabel("z [m]")
    axes[3].legend(fontsize=8)
    axes[3].set_xlabel("t [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
    return _save(fig, out, number)


def _compare(out: Path, number: int, t_a: np.ndarray, a: np.ndarray, t_b: np.ndarray, b: np.ndarray,
             names: Sequence[str], labels: tuple[str, str] = ("fault-free", "faulty")) -> Path:
    n = len(names)
    fig = _figure((8, 1.6 * n + 0.6))
    axes = fig.subplots(n, 1, sharex=True, squeeze=False)
    for k in range(n):
        ax = axes[k, 0]
        ax.plot(t_a, a[:, k], "k-", lw=1.0, label=labels[0])
        ax.plot(t_b, b[:, k], "r--", lw=0.9, label=labels[1])
        ax.set_ylabel(names[k])
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8, loc="upper left")
    axes[-1, 0].set_xlabel("t [s]")
    return _save(fig, out, number)


def outputs_figure(out: Path, free: Trace, faulty: Trace) -> Path:
    """Fig. 9: x, y, z, φ, θ, ψ."""
    sel = [0, 1, 2, 6, 7, 8]
    names = ("x [m]", "y [m]", "z [m]", "φ [rad]", "θ [rad]", "ψ [rad]")
    return _compare(out, 9, free.time_s, free.state[:, sel], faulty.time_s, faulty.state[:, sel], names)


def controller_outputs_figure(out: Path, free: Trace, faulty: Trace) -> Path:
    """Fig. 10: U_T (the paper's U_4 here, U_1 in §5.2), U_φ, U_θ, U_ψ."""
    names = ("U_T [N]", "U_φ [N m]", "U_θ [N m]", "U_ψ [N m]")
    return _compare(out, 10, free.time_s, free.u_cmd, faulty.time_s, faulty.u_cmd, names)


def motor_outputs_figure(out: Path, free: Trace, faulty: Trace, thrust_coeff_n_s2: float) -> Path:
    """Fig. 11: each rotor's commanded thrust b ω²_cmd."""
    n = free.rotor_cmd_omega_sq.shape[1]
    names = [f"F{i + 1} [N]" for i in range(n)]
    return _compare(out, 11, free.time_s, thrust_coeff_n_s2 * free.rotor_cmd_omega_sq, faulty.time_s,
                    thrust_coeff_n_s2 * faulty.rotor_cmd_omega_sq, names)


# -- trajectories (Figs. 16-21) -------------------------------------------------------------------
_STYLES = ("b-", "r--", "g-.", "m:", "c-")


def trajectory_figure(out: Path, number: int, flights: Sequence[Flight],
                      window_s: tuple[float, float] | None = None) -> Path:
    """3-D path against the reference, and the tracking error over time, for each flight."""
    fig = _figure((11, 4.8))
    ax3 = fig.add_subplot(1, 2, 1, projection="3d")
    axe = fig.add_subplot(2, 2, 2)
    axz = fig.add_subplot(2, 2, 4, sharex=axe)
    ref_done = False
    for k, f in enumerate(flights):
        m = np.ones(len(f.t_s), dtype=bool)
        if window_s is not None:
            m = (f.t_s >= window_s[0]) & (f.t_s <= window_s[1])
        style = _STYLES[k % len(_STYLES)]
        if not ref_done:
            ax3.plot(f.ref_m[m, 0], f.ref_m[m, 1], f.ref_m[m, 2], "k:", lw=1.2, label="reference")
            axz.plot(f.t_s[m], f.ref_m[m, 2], "k:", lw=1.0, label="reference")
            ref_done = True
        ax3.plot(f.pos_m[m, 0], f.pos_m[m, 1], f.pos_m[m, 2], style, lw=1.0, label=f.label)
        err = np.linalg.norm(f.pos_m[m] - f.ref_m[m], axis=1)
        axe.plot(f.t_s[m], err, style, lw=0.9, label=f.label)
        axz.plot(f.t_s[m], f.pos_m[m, 2], style, lw=0.9, label=f.label)
        for t, text in f.marks:
            i = int(np.searchsorted(f.t_s, t))
            if 0 <= i < len(f.t_s):
                ax3.scatter([f.pos_m[i, 0]], [f.pos_m[i, 1]], [f.pos_m[i, 2]], s=18, color="k")
                ax3.text(f.pos_m[i, 0], f.pos_m[i, 1], f.pos_m[i, 2], f" {text}", fontsize=7)
    ax3.set_xlabel("x (north) [m]")
    ax3.set_ylabel("y (west) [m]")
    ax3.set_zlabel("z [m]")
    ax3.legend(fontsize=7, loc="upper left")
    axe.set_ylabel("|p − r| [m]")
    axe.set_yscale("symlog", linthresh=0.1)
    axe.grid(alpha=0.3)
    axe.legend(fontsize=7)
    axz.set_ylabel("z [m]")
    axz.set_xlabel("t [s]")
    axz.grid(alpha=0.3)
    if flights and flights[0].marks:
        _vlines(axz, flights[0].marks)
    return _save(fig, out, number)


# -- fault parking (Figs. 22-24) ------------------------------------------------------------------
def parking_altitude_figure(out: Path, t_s: np.ndarray, z_m: np.ndarray, vz_m_s: np.ndarray,
                            euler_rad: np.ndarray, marks: Sequence[tuple[float, str]],
                            window_s: tuple[float, float]) -> Path:
    """Fig. 22: altitude, vertical speed and attitude through hold, land and touchdown."""
    m = (t_s >= window_s[0]) & (t_s <= window_s[1])
    fig = _figure((8, 6.5))
    axes = fig.subplots(3, 1, sharex=True)
    axes[0].plot(t_s[m], z_m[m], lw=1.0)
    axes[0].set_ylabel("z [m]")
    axes[1].plot(t_s[m], vz_m_s[m], lw=1.0)
    axes[1].axhline(-0.5, color="k", ls=":", lw=0.8)
    axes[1].set_ylabel("v_z [m/s]")
    for k, name in enumerate(("φ", "θ")):
        axes[2].plot(t_s[m], np.degrees(euler_rad[m, k]), lw=0.9, label=name)
    axes[2].set_ylabel("attitude [deg]")
    axes[2].legend(fontsize=8)
    axes[2].set_xlabel("t [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
        _vlines(ax, marks)
    return _save(fig, out, number=22)


def u1_injection_figure(out: Path, t_s: np.ndarray, u_t_cmd_n: np.ndarray, fault_n: np.ndarray,
                        weight_n: float, marks: Sequence[tuple[float, str]],
                        window_s: tuple[float, float]) -> Path:
    """Fig. 23: the injected fault on U_1 and the thrust that acts (commanded + fault)."""
    m = (t_s >= window_s[0]) & (t_s <= window_s[1])
    fig = _figure((8, 5))
    axes = fig.subplots(2, 1, sharex=True)
    axes[0].plot(t_s[m], fault_n[m], "k-", lw=1.2, label="injected fault f_T")
    axes[0].set_ylabel("[N]")
    axes[1].plot(t_s[m], u_t_cmd_n[m], "b-", lw=1.0, label="U_1 commanded")
    axes[1].plot(t_s[m], u_t_cmd_n[m] + fault_n[m], "r--", lw=1.0, label="U_1 acting (commanded + fault)")
    axes[1].axhline(weight_n, color="0.4", ls=":", lw=0.8, label="m g")
    axes[1].set_ylabel("[N]")
    axes[1].set_xlabel("t [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="upper right")
        _vlines(ax, marks)
    return _save(fig, out, number=23)


def u1_compensation_figure(out: Path, t_s: np.ndarray, fault_n: np.ndarray, est_n: np.ndarray,
                           comp_t_s: np.ndarray, comp_n: np.ndarray, marks: Sequence[tuple[float, str]],
                           window_s: tuple[float, float], cap_n: float) -> Path:
    """Fig. 24: the compensation streamed on U_1 (−f̂_T) against the fault it cancels."""
    m = (t_s >= window_s[0]) & (t_s <= window_s[1])
    mc = (comp_t_s >= window_s[0]) & (comp_t_s <= window_s[1])
    fig = _figure((8, 3.6))
    ax = fig.subplots(1, 1)
    ax.plot(t_s[m], fault_n[m], "k-", lw=1.2, label="true fault f_T")
    ax.plot(t_s[m], est_n[m], "r--", lw=1.0, label="estimate f̂_T")
    ax.plot(comp_t_s[mc], comp_n[mc], "b-", lw=0.9, alpha=0.8, label="compensation on U_1 (FTC_COMPENSATION)")
    for s in (cap_n, -cap_n):
        ax.axhline(s, color="0.4", ls=":", lw=0.8)
    ax.set_ylabel("[N]")
    ax.set_xlabel("t [s]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower left")
    _vlines(ax, marks)
    return _save(fig, out, number=24)


# -- the pair runner's own figures ------------------------------------------------------------------
def pair_figures(out: Path, data: PairData, ref_m: np.ndarray, marks: Sequence[tuple[float, str]],
                 title: str) -> list[Path]:
    """For a single pair run: estimates vs truth, path, altitude, U_T (named by content, not number)."""
    paths: list[Path] = []
    t = data.truth_t_s
    tt = data.trace_t_s
    if len(t) == 0:
        return paths
    fig = _figure((8, 5.5))
    axes = fig.subplots(2, 1, sharex=True)
    axes[0].plot(t, data.truth_u_fault[:, 0], "k-", lw=1.2, label="true f_T")
    if "f_hat_thrust" in data.trace:
        axes[0].plot(tt, data.trace["f_hat_thrust"], "r--", lw=0.9, label="f̂_T")
    axes[0].set_ylabel("thrust fault [N]")
    n = data.truth_rotor_offset.shape[1]
    for i in range(n):
        col = f"f_hat_rotor{i + 1}_omega_sq"
        if col in data.trace:
            axes[1].plot(tt, data.trace[col], lw=0.8, label=f"f̂ rotor {i + 1}")
    if np.any(data.truth_rotor_offset):
        axes[1].plot(t, data.truth_rotor_offset, "k:", lw=0.8)
    axes[1].set_ylabel("rotor ω² offset [rad²/s²]")
    axes[1].set_xlabel("t [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper left")
        _vlines(ax, marks)
    paths.append(_save_titled(fig, out / "fig_estimates.png", f"{title}: estimates vs truth"))

    fig = _figure((8, 7))
    axes = fig.subplots(3, 1, sharex=True)
    for k, name in enumerate(("x [m]", "y [m]", "z [m]")):
        axes[k].plot(t, data.truth_pos_m[:, k], "b-", lw=1.0, label="true")
        axes[k].plot(t, ref_m[:, k], "k:", lw=1.0, label="scenario reference")
        axes[k].set_ylabel(name)
        axes[k].grid(alpha=0.3)
        _vlines(axes[k], marks)
    axes[0].legend(fontsize=7)
    axes[-1].set_xlabel("t [s]")
    paths.append(_save_titled(fig, out / "fig_position.png", f"{title}: position"))

    if len(data.u_t_ms):
        fig = _figure((8, 3.2))
        ax = fig.subplots(1, 1)
        ax.plot(data.u_t_ms / 1000.0, data.u_cmd[:, 0], "b-", lw=0.8,
                label="U_T commanded (actuator outputs)")
        ax.plot(t, data.truth_u_fault[:, 0], "k-", lw=1.0, label="true f_T")
        ax.set_ylabel("[N]")
        ax.set_xlabel("t [s]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
        _vlines(ax, marks)
        paths.append(_save_titled(fig, out / "fig_thrust.png", f"{title}: thrust"))
    return paths
