"""PNG plots of a :class:`sitl.trace.Trace`: trajectory, attitude, altitude, rotors, faults.

Owns: figure layout only. Must not touch: the simulation; matplotlib is imported here (with the
non-interactive Agg backend) so nothing else pays its import cost.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from sitl.trace import Trace  # noqa: E402


def _mark_events(ax: plt.Axes, tr: Trace) -> None:
    for e in tr.events:
        if e.kind in ("fault_start", "fault_end", "crash", "touchdown", "liftoff"):
            ax.axvline(e.time_s, color="r" if e.kind == "crash" else "0.6", lw=0.8, ls="--")


def write_plots(tr: Trace, out_dir: str | Path) -> list[Path]:
    """Write trajectory.png, attitude.png, altitude.png, rotors.png, fault.png; return the paths."""
    d = Path(out_dir)
    d.mkdir(parents=True, exist_ok=True)
    t = tr.time_s
    paths: list[Path] = []

    def save(fig: plt.Figure, name: str) -> None:
        fig.suptitle(f"{tr.name}: {name}")
        fig.tight_layout()
        p = d / f"{name}.png"
        fig.savefig(p, dpi=90)
        plt.close(fig)
        paths.append(p)

    fig = plt.figure(figsize=(10, 5))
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
    ax2.plot(t, err)
    ax2.set_xlabel("t [s]")
    ax2.set_ylabel("|position error| [m]")
    _mark_events(ax2, tr)
    save(fig, "trajectory")

    fig, axs = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    for k, name in enumerate(("roll phi", "pitch theta", "yaw psi")):
        axs[k].plot(t, np.degrees(tr.euler_rad[:, k]), label="true")
        axs[k].plot(t, np.degrees(tr.measured[:, 6 + k]), lw=0.5, alpha=0.6, label="measured")
        axs[k].set_ylabel(f"{name} [deg]")
        _mark_events(axs[k], tr)
    axs[0].legend()
    axs[-1].set_xlabel("t [s]")
    save(fig, "attitude")

    fig, axs = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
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
    save(fig, "altitude")

    fig, axs = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    n = tr.rotor_cmd_omega_sq.shape[1]
    for i in range(n):
        axs[0].plot(t, tr.rotor_cmd_omega_sq[:, i], lw=0.8, label=f"rotor {i + 1}")
        axs[1].plot(t, tr.rotor_omega_sq_eff[:, i], lw=0.8, label=f"rotor {i + 1}")
    axs[0].set_ylabel("commanded ω² [rad²/s²]")
    axs[1].set_ylabel("effective ω² [rad²/s²]")
    axs[0].legend(ncol=n)
    axs[-1].set_xlabel("t [s]")
    save(fig, "rotors")

    fig, axs = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for k, name in enumerate(("U_T [N]", "U_phi [N m]", "U_theta [N m]", "U_psi [N m]")):
        axs[0].plot(t, tr.fault_u_offset[:, k], label=name)
    axs[0].set_ylabel("true fault in U")
    axs[0].legend()
    for i in range(n):
        axs[1].plot(t, tr.fault_rotor_omega_sq_offset[:, i], label=f"rotor {i + 1}")
    axs[1].set_ylabel("rotor ω² offset [rad²/s²]")
    axs[1].legend(ncol=n)
    for a in axs:
        _mark_events(a, tr)
    axs[-1].set_xlabel("t [s]")
    save(fig, "fault")
    return paths
