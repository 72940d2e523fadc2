"""PNG plots of a :class:`sitl.trace.Trace`: trajectory, attitude, altitude, rotors, faults.

Owns: figure layout. Must not touch: the simulation; matplotlib is imported here (its Agg canvas,
no pyplot) so nothing else pays its import cost.

Each figure is written by its own function (:data:`FIGURES`), so a caller can draw them in
several processes. How a figure becomes its PNG in one drawing pass (one layout, each legend
searched once): :mod:`sitl.png_figure`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from sitl.png_figure import new_figure, save_png
from sitl.trace import Trace

#: resolution of the PNGs [dots per inch]
SAVE_DPI = 90


def _figure(figsize_in: tuple[float, float]) -> Figure:
    return new_figure(figsize_in, SAVE_DPI)


def _mark_events(ax: Axes, tr: Trace) -> None:
    for e in tr.events:
        if e.kind in ("fault_start", "fault_end", "crash", "touchdown", "liftoff"):
            ax.axvline(e.time_s, color="r" if e.kind == "crash" else "0.6", lw=0.8, ls="--")


def _save(fig: Figure, tr: Trace, name: str, out_dir: Path) -> Path:
    fig.suptitle(f"{tr.name}: {name}")
    return save_png(fig, out_dir / f"{name}.png")


def _trajectory(tr: Trace) -> Figure:
    fig = _figure((10, 5))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    ax.plot(tr.reference_pos_m[:, 0], tr.reference_pos_m[:, 1], tr.reference_pos_m[:, 2], "k--", lw=0.8,
            label="reference")
    ax.plot(tr.pos_m[:, 0], tr.pos_m[:, 1], tr.pos_m[:, 2], lw=1.0, label="vehicle")
    ax.set_xlabel("x north [m]")
    ax.set_ylabel("y west [m]")
    ax.set_zlabel("z up [m]")
    zc = float(np.mean(tr.pos_m[:, 2]))
    zr = max(1.0, float(np.ptp(tr.pos_m[:, 2])))  # a flat flight would autoscale to µm
    ax.set_zlim(zc - zr, zc + zr)
    ax.legend()
    ax2 = fig.add_subplot(1, 2, 2)
    err = np.linalg.norm(tr.pos_m - tr.reference_pos_m, axis=1)
    ax2.plot(tr.time_s, err)
    ax2.set_xlabel("t [s]")
    ax2.set_ylabel("|position error| [m]")
    _mark_events(ax2, tr)
    return fig


def _attitude(tr: Trace) -> Figure:
    fig = _figure((9, 7))
    axs = fig.subplots(3, 1, sharex=True)
    for k, name in enumerate(("roll phi", "pitch theta", "yaw psi")):
        axs[k].plot(tr.time_s, np.degrees(tr.euler_rad[:, k]), label="true")
        axs[k].plot(tr.time_s, np.degrees(tr.measured[:, 6 + k]), lw=0.5, alpha=0.6, label="measured")
        axs[k].set_ylabel(f"{name} [deg]")
        _mark_events(axs[k], tr)
    axs[0].legend()
    axs[-1].set_xlabel("t [s]")
    return fig


def _altitude(tr: Trace) -> Figure:
    t = tr.time_s
    fig = _figure((9, 7))
    axs = fig.subplots(3, 1, sharex=True)
    axs[0].plot(t, tr.measured[:, 2], lw=0.5, alpha=0.6, label="measured")
    axs[0].plot(t, tr.pos_m[:, 2], label="true")
    axs[0].plot(t, tr.reference_pos_m[:, 2], "k--", lw=0.8, label="reference")
    axs[0].set_ylabel("z [m]")
    axs[0].legend()
    axs[1].plot(t, tr.vel_m_s[:, 2])
    axs[1].set_ylabel("vz [m/s]")
    axs[2].plot(t, tr.u_cmd[:, 0])
    axs[2].set_ylabel("U_T commanded [N]")
    for a in axs:
        _mark_events(a, tr)
    axs[-1].set_xlabel("t [s]")
    return fig


def _rotors(tr: Trace) -> Figure:
    fig = _figure((9, 6))
    axs = fig.subplots(2, 1, sharex=True)
    n = tr.rotor_cmd_omega_sq.shape[1]
    for i in range(n):
        axs[0].plot(tr.time_s, tr.rotor_cmd_omega_sq[:, i], lw=0.8, label=f"rotor {i + 1}")
        axs[1].plot(tr.time_s, tr.rotor_omega_sq_eff[:, i], lw=0.8, label=f"rotor {i + 1}")
    axs[0].set_ylabel("commanded ω² [rad²/s²]")
    axs[1].set_ylabel("effective ω² [rad²/s²]")
    axs[0].legend(ncol=n)
    axs[-1].set_xlabel("t [s]")
    return fig


def _fault(tr: Trace) -> Figure:
    fig = _figure((9, 6))
    axs = fig.subplots(2, 1, sharex=True)
    for k, name in enumerate(("U_T [N]", "U_phi [N m]", "U_theta [N m]", "U_psi [N m]")):
        axs[0].plot(tr.time_s, tr.fault_u_offset[:, k], label=name)
    axs[0].set_ylabel("true fault in U")
    axs[0].legend()
    n = tr.fault_rotor_omega_sq_offset.shape[1]
    for i in range(n):
        axs[1].plot(tr.time_s, tr.fault_rotor_omega_sq_offset[:, i], label=f"rotor {i + 1}")
    axs[1].set_ylabel("rotor ω² offset [rad²/s²]")
    axs[1].legend(ncol=n)
    for a in axs:
        _mark_events(a, tr)
    axs[-1].set_xlabel("t [s]")
    return fig


#: every figure by its file's name (without ``.png``), in the order they are written
FIGURES: dict[str, Callable[[Trace], Figure]] = {
    "trajectory": _trajectory, "attitude": _attitude, "altitude": _altitude, "rotors": _rotors,
    "fault": _fault,
}


def write_plots(tr: Trace, out_dir: str | Path, names: Sequence[str] | None = None) -> list[Path]:
    """Write the PNGs of :data:`FIGURES` (only ``names`` if given, in that order) into
    ``out_dir``; return their paths."""
    d = Path(out_dir)
    d.mkdir(parents=True, exist_ok=True)
    paths = []
    for name in FIGURES if names is None else names:
        paths.append(_save(FIGURES[name](tr), tr, name, d))
    return paths
