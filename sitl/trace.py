"""The result of a run: arrays at the output rate plus the event list, savable as npz + CSV.

Owns: :class:`Trace` (columns, units, save/load) and :class:`TraceRecorder` (collects samples
from a :class:`sitl.sim.Simulator` in plain lists and turns them into arrays once).
Must not touch: the simulation itself (it only reads a simulator's public attributes).

File format (``trace.npz``; every array has the sample index first):

==========================  ========  =====================================================
key                         shape     meaning (model frame NWU/FLU)
==========================  ========  =====================================================
time_s                      (N,)      sim time of the sample
state                       (N, 12)   true x y z [m], vx vy vz [m/s], phi theta psi [rad],
                                      p q r [rad/s]
measured                    (N, 12)   the same as measured (with sensor noise)
reference_pos_m             (N, 3)    the position reference tracked
u_cmd                       (N, 4)    U commanded (U_T [N], U_phi U_theta U_psi [N m])
rotor_cmd_omega_sq          (N, n)    mixer output [rad²/s²] (before faults)
rotor_omega_rad_s           (N, n)    healthy (shadow) motor speed
rotor_omega_sq_eff          (N, n)    ω² acting on the body (after faults)
fault_u_offset              (N, 4)    true fault in U (docs/ARCHITECTURE.md)
fault_rotor_omega_sq_offset (N, n)    true per-rotor ω² fault
fault_rotor_effectiveness   (N, n)    true per-rotor effectiveness
flags                       (N, 3)    armed, on_ground, crashed (0/1)
event_tick, event_time_s,   (E,)      events: tick, time, kind, detail
event_kind, event_detail
name                        ()        scenario name
==========================  ========  =====================================================

``events.csv`` beside it lists the events (tick, time_s, kind, detail) for reading by eye.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from sitl.sim import Simulator

#: zlib level of trace.npz: 1 writes a 300 s trace at 100 Hz in half the time of numpy's
#: default (6) for a file ~1.5 % larger
NPZ_DEFLATE_LEVEL = 1

STATE_NAMES = ("x_m", "y_m", "z_m", "vx_m_s", "vy_m_s", "vz_m_s", "phi_rad", "theta_rad", "psi_rad",
               "p_rad_s", "q_rad_s", "r_rad_s")


@dataclass(frozen=True)
class TraceEvent:
    tick: int
    time_s: float
    kind: str
    detail: str = ""


@dataclass
class Trace:
    name: str
    time_s: np.ndarray
    state: np.ndarray
    measured: np.ndarray
    reference_pos_m: np.ndarray
    u_cmd: np.ndarray
    rotor_cmd_omega_sq: np.ndarray
    rotor_omega_rad_s: np.ndarray
    rotor_omega_sq_eff: np.ndarray
    fault_u_offset: np.ndarray
    fault_rotor_omega_sq_offset: np.ndarray
    fault_rotor_effectiveness: np.ndarray
    flags: np.ndarray
    events: list[TraceEvent] = field(default_factory=list)

    _ARRAYS = ("time_s", "state", "measured", "reference_pos_m", "u_cmd", "rotor_cmd_omega_sq",
               "rotor_omega_rad_s", "rotor_omega_sq_eff", "fault_u_offset", "fault_rotor_omega_sq_offset",
               "fault_rotor_effectiveness", "flags")

    # -- views ------------------------------------------------------------------------------
    @property
    def pos_m(self) -> np.ndarray:
        return self.state[:, 0:3]

    @property
    def vel_m_s(self) -> np.ndarray:
        return self.state[:, 3:6]

    @property
    def euler_rad(self) -> np.ndarray:
        return self.state[:, 6:9]

    @property
    def crashed(self) -> bool:
        return any(e.kind == "crash" for e in self.events)

    def events_of(self, kind: str) -> list[TraceEvent]:
        return [e for e in self.events if e.kind == kind]

    def window(self, t0_s: float, t1_s: float) -> np.ndarray:
        """Boolean mask of samples with t0 <= t < t1."""
        return (self.time_s >= t0_s) & (self.time_s < t1_s)

    # -- files ------------------------------------------------------------------------------
    def save(self, out_dir: str | Path) -> Path:
        """Write ``trace.npz`` and ``events.csv`` into ``out_dir``; returns the npz path."""
        d = Path(out_dir)
        d.mkdir(parents=True, exist_ok=True)
        arrays = {k: getattr(self, k) for k in self._ARRAYS}
        ev = self.events
        path = d / "trace.npz"
        arrays.update(
            name=np.array(self.name),
            event_tick=np.array([e.tick for e in ev], dtype=np.int64),
            event_time_s=np.array([e.time_s for e in ev], dtype=float),
            event_kind=np.array([e.kind for e in ev], dtype=str),
            event_detail=np.array([e.detail for e in ev], dtype=str),
        )
        # np.savez_compressed's format (a zip of .npy members) at a faster deflate level, the
        # members deflating would hardly shrink stored; imported here, as a plot worker loads
        # this module but never writes a trace (zipfile and the thread pool: ~12 ms of its start)
        from sitl.npz import write_npz

        write_npz(path, arrays, NPZ_DEFLATE_LEVEL)
        with (d / "events.csv").open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["tick", "time_s", "kind", "detail"])
            for e in ev:
                w.writerow([e.tick, f"{e.time_s:.3f}", e.kind, e.detail])
        return path

    @classmethod
    def load(cls, path: str | Path) -> Trace:
        p = Path(path)
        if p.is_dir():
            p = p / "trace.npz"
        with np.load(p) as z:
            cols = (z["event_tick"], z["event_time_s"], z["event_kind"], z["event_detail"])
            events = [TraceEvent(int(t), float(s), str(k), str(d)) for t, s, k, d in zip(*cols, strict=True)]
            return cls(name=str(z["name"]), events=events, **{k: z[k] for k in cls._ARRAYS})


class TraceRecorder:
    """Appends one row per call; cheap enough to call at the output rate. Rows also come in
    blocks, from the Simulator's compiled ticks (:meth:`add_rows`): one flat row holds
    :attr:`Trace._ARRAYS` side by side (:func:`row_widths`)."""

    def __init__(self, name: str) -> None:
        self.name = name
        self._rows: list[tuple[float, ...]] = []
        self._blocks: list[np.ndarray] = []
        self._n_rotors: int | None = None
        self.events: list[TraceEvent] = []

    def record(self, sim: Simulator) -> None:
        tr = sim.truth()
        self._n_rotors = sim.n_rotors
        self._rows.append((sim.time_s, *sim.state_vector, *sim.measurement_vector, *sim.reference.pos_m,
                           *sim.u_cmd, *sim.rotor_cmd_omega_sq, *sim.rotor_omega_rad_s,
                           *sim.rotor_omega_sq_effective, *tr.u_offset, *tr.rotor_omega_sq_offset,
                           *tr.rotor_effectiveness, float(sim.armed), float(sim.on_ground),
                           float(sim.crashed)))

    def add_rows(self, rows: np.ndarray, n_rotors: int) -> None:
        """Rows (R, sum(row_widths(n_rotors))) recorded elsewhere, after those recorded so far."""
        self._flush()
        self._n_rotors = n_rotors
        self._blocks.append(rows)

    def _flush(self) -> None:
        if self._rows:
            self._blocks.append(np.asarray(self._rows, dtype=float))
            self._rows = []

    def add_events(self, sim: Simulator) -> None:
        for e in sim.pop_events():
            self.events.append(TraceEvent(e.tick, e.time_s, e.kind.value, e.detail))

    def finish(self) -> Trace:
        self._flush()
        widths = row_widths(self._n_rotors or 0)
        flat = (np.concatenate(self._blocks) if self._blocks else np.zeros((0, sum(widths))))
        arrays: dict[str, np.ndarray] = {}
        k = 0
        for name, w in zip(Trace._ARRAYS, widths, strict=True):
            arrays[name] = np.ascontiguousarray(flat[:, k:k + w])
            k += w
        arrays["time_s"] = arrays["time_s"].reshape(-1)
        return Trace(name=self.name, events=list(self.events), **arrays)


def row_widths(n_rotors: int) -> tuple[int, ...]:
    """Columns of each of :attr:`Trace._ARRAYS` in one flat row, for ``n_rotors`` rotors."""
    n = n_rotors
    return (1, 12, 12, 3, 4, n, n, n, 4, n, n, 3)
