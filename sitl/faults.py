"""Faults as data and their application to the rotors and the generalized input.

Owns: the :class:`Fault` record (target, kind, waveform, window), the waveforms, the
null model :class:`NoFault` and :class:`FaultSet`, which maps the healthy rotor ω² (after the
motor lag) to the effective ω² and the channel offsets that act on the body, through the fault
table and its compiled application :func:`apply_faults` (numba via :mod:`companion.model.jit`; shared with
the batched kernel, :mod:`sitl.batch`).
Must not touch: the motor state, the controller, time keeping, noise or I/O.

Kinds and what ``amplitude`` means for each (the waveform scales it):

==================  ====================  ==========================================
kind                target                effect
==================  ====================  ==========================================
``offset``          thrust/roll/pitch/yaw  adds ``a(t)`` N or N m to that channel of U
``offset``          rotor                  adds ``a(t)/b`` to the rotor's ω² (a in N)
``omega_sq_offset`` rotor                  adds ``a(t)`` rad²/s² to the rotor's ω² (eq. 46)
``loe``             rotor                  ω² ← (1 - a(t))·ω² (eq. 40, a is the fraction f)
``loe``             channel                channel ← (1 - a(t))·channel (offset -a(t)·U_k)
``total_loss``      rotor                  ω² ← 0
``stuck``           rotor                  ω² frozen at its value when the fault starts
==================  ====================  ==========================================
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np

from companion.model.config import require
from companion.model.jit import jit

Target = Literal["thrust", "roll", "pitch", "yaw", "rotor"]
Kind = Literal["offset", "omega_sq_offset", "loe", "total_loss", "stuck"]
Waveform = Literal["constant", "step", "ramp", "sine"]

CHANNELS: tuple[str, ...] = ("thrust", "roll", "pitch", "yaw")
_ROTOR_ONLY = ("omega_sq_offset", "total_loss", "stuck")


@dataclass(frozen=True)
class Fault:
    """One fault. ``end_s = None`` means it lasts to the end of the run.

    Waveforms: ``constant`` and ``step`` (the same thing: ``a`` inside the window, 0 outside;
    both names are accepted because both read naturally in scenario files), ``ramp`` (0 at
    ``start_s`` rising linearly to ``a`` over ``ramp_s``), ``sine`` (``a·sin(2π f t + phase)``
    with ``t`` the sim time, as the paper's eqs. 44–46 write it, or ``t - start_s`` when
    ``relative_time``).
    """

    target: Target
    kind: Kind
    rotor: int = 0
    waveform: Waveform = "constant"
    amplitude: float = 0.0
    frequency_hz: float = 0.0
    phase_rad: float = 0.0
    start_s: float = 0.0
    end_s: float | None = None
    ramp_s: float = 0.0
    relative_time: bool = False

    def __post_init__(self) -> None:
        if self.target == "rotor":
            require(self.rotor >= 1, "rotor", f"target 'rotor' needs a rotor number >= 1, got {self.rotor}")
        else:
            require(self.rotor == 0, "rotor", f"only for target 'rotor' (target is {self.target!r})")
            require(self.kind in ("offset", "loe"), "kind",
                    f"{self.kind!r} acts on a rotor; a channel takes 'offset' or 'loe'")
        require(self.start_s >= 0.0, "start_s", "must be >= 0")
        require(self.end_s is None or self.end_s > self.start_s, "end_s", "must be after start_s")
        require(self.frequency_hz >= 0.0, "frequency_hz", "must be >= 0")
        require(self.ramp_s >= 0.0, "ramp_s", "must be >= 0")
        if self.waveform == "ramp":
            require(self.ramp_s > 0.0, "ramp_s", "a ramp needs ramp_s > 0")
        if self.kind == "loe" and self.waveform != "sine":
            require(0.0 <= self.amplitude <= 1.0, "amplitude", "a loss of effectiveness is in [0, 1]")

    def active(self, t_s: float) -> bool:
        return t_s >= self.start_s and (self.end_s is None or t_s < self.end_s)

    def value(self, t_s: float) -> float:
        """The waveform ``a(t)`` (0 outside the window)."""
        if not self.active(t_s):
            return 0.0
        w = self.waveform
        if w == "sine":
            tt = t_s - self.start_s if self.relative_time else t_s
            return self.amplitude * math.sin(2.0 * math.pi * self.frequency_hz * tt + self.phase_rad)
        if w == "ramp":
            return self.amplitude * min(1.0, (t_s - self.start_s) / self.ramp_s)
        return self.amplitude


class FaultModel(Protocol):
    """Maps healthy rotor ω² to what acts on the body at time t."""

    def apply(self, t_s: float, omega_sq_healthy: Sequence[float]
              ) -> tuple[list[float], tuple[float, float, float, float]]: ...

    def edges(self, t_prev_s: float, t_s: float) -> list[tuple[str, int]]: ...


_ZERO4 = (0.0, 0.0, 0.0, 0.0)


class NoFault:
    """The null fault model: effective = healthy, no channel offsets."""

    def apply(self, t_s: float, omega_sq_healthy: Sequence[float]
              ) -> tuple[list[float], tuple[float, float, float, float]]:
        return list(omega_sq_healthy), _ZERO4

    def edges(self, t_prev_s: float, t_s: float) -> list[tuple[str, int]]:
        return []


# ============================================== the fault table and its compiled application
# One row per fault (columns F_*), read by :func:`apply_faults`, which both the Simulator (through
# FaultSet) and the batched kernel (sitl.batch) run: one implementation of the fault maths.
F_TARGET, F_KIND, F_ROTOR, F_WAVE, F_AMP, F_FREQ, F_PHASE, F_START, F_END, F_RAMP, F_REL, F_STUCK = range(12)
NF = 12
TARGET_CODES = {"thrust": 0, "roll": 1, "pitch": 2, "yaw": 3, "rotor": 4}
KIND_CODES = {"offset": 0, "omega_sq_offset": 1, "loe": 2, "total_loss": 3, "stuck": 4}
WAVE_CODES = {"constant": 0, "step": 0, "ramp": 1, "sine": 2}


def fault_row(f: Fault) -> np.ndarray:
    """One :class:`Fault` as a row of the fault table (F_* columns; rotor 0-based; end +inf when
    open; F_STUCK NaN until a stuck rotor freezes)."""
    row = np.zeros(NF)
    row[F_TARGET] = TARGET_CODES[f.target]
    row[F_KIND] = KIND_CODES[f.kind]
    row[F_ROTOR] = max(0, f.rotor - 1)
    row[F_WAVE] = WAVE_CODES[f.waveform]
    row[F_AMP] = f.amplitude
    row[F_FREQ] = f.frequency_hz
    row[F_PHASE] = f.phase_rad
    row[F_START] = f.start_s
    row[F_END] = np.inf if f.end_s is None else f.end_s
    row[F_RAMP] = f.ramp_s
    row[F_REL] = 1.0 if f.relative_time else 0.0
    row[F_STUCK] = np.nan
    return row


@jit()
def fault_value(fr: np.ndarray, t: float) -> float:
    """:meth:`Fault.value` on a table row."""
    if not (t >= fr[F_START] and t < fr[F_END]):
        return 0.0
    w = fr[F_WAVE]
    if w == 2.0:
        tt = t - fr[F_START] if fr[F_REL] != 0.0 else t
        return fr[F_AMP] * math.sin(2.0 * math.pi * fr[F_FREQ] * tt + fr[F_PHASE])
    if w == 1.0:
        return fr[F_AMP] * min(1.0, (t - fr[F_START]) / fr[F_RAMP])
    return fr[F_AMP]


@jit(aot="void(f8[:, ::1], i8, f8, f8[::1], f8, f8[:, ::1], f8[::1], f8[::1])")
def apply_faults(ft: np.ndarray, nf: int, t: float, w2: np.ndarray, b: float, mix: np.ndarray,
                 chan: np.ndarray, prod: np.ndarray) -> None:
    """The faults of table ``ft`` (first ``nf`` rows) at time t: rotor faults in table order on
    ``w2`` (healthy ω² in, effective out), then the channel offsets / losses into ``chan`` (4).
    ``mix`` rows 0..3 are eq. 5 (for a channel loss: what the rotors produce); ``prod`` is
    scratch (4). A stuck rotor's frozen ω² is kept in its row (F_STUCK) and dropped outside
    its window."""
    for k in range(4):
        chan[k] = 0.0
    for k in range(nf):
        fr = ft[k]
        if not (t >= fr[F_START] and t < fr[F_END]):
            if not math.isnan(fr[F_STUCK]):  # a read, not a store, on the common path
                fr[F_STUCK] = np.nan
            continue
        if fr[F_TARGET] != 4.0:
            continue
        a = fault_value(fr, t)
        i = int(fr[F_ROTOR])
        kind = fr[F_KIND]
        if kind == 1.0:
            w2[i] = max(0.0, w2[i] + a)
        elif kind == 0.0:
            w2[i] = max(0.0, w2[i] + a / b)
        elif kind == 2.0:
            w2[i] = max(0.0, (1.0 - a) * w2[i])
        elif kind == 3.0:
            w2[i] = 0.0
        else:  # stuck: frozen at the output it had when the fault began
            if math.isnan(fr[F_STUCK]):
                fr[F_STUCK] = w2[i]
            w2[i] = fr[F_STUCK]
    produced_done = False
    for k in range(nf):
        fr = ft[k]
        if fr[F_TARGET] == 4.0 or not (t >= fr[F_START] and t < fr[F_END]):
            continue
        a = fault_value(fr, t)
        ch = int(fr[F_TARGET])
        if fr[F_KIND] == 0.0:
            chan[ch] += a
        else:  # loe on a channel: that channel delivers (1 - a) of what the rotors make
            if not produced_done:
                for j in range(4):
                    acc = 0.0
                    for i in range(w2.shape[0]):
                        acc += mix[j, i] * w2[i]
                    prod[j] = acc
                produced_done = True
            chan[ch] -= a * prod[ch]


class FaultSet:
    """Several faults, applied in list order (rotor faults first, then channel faults).

    The faults as :class:`Fault` records (``faults``) and as the table :func:`apply_faults`
    reads; the table holds the only mutable fault state, the ω² a ``stuck`` rotor froze at (in
    its own row, so adding or removing other faults does not unfreeze it). An empty set is the
    :class:`NoFault` behaviour.
    """

    def __init__(self, faults: Sequence[Fault], thrust_coeff_n_s2: float,
                 mix_rows: Sequence[Sequence[float]]) -> None:
        self.faults: list[Fault] = []
        self._b = thrust_coeff_n_s2
        self.mix = np.array(mix_rows, dtype=np.float64)
        self.table = np.zeros((0, NF))
        self._prod = np.zeros(4)
        self._edge_times_s: list[float] = []
        #: counts the changes of the set (a caller holding a copy of the table compares it)
        self.version = 0
        for f in faults:
            self.add(f)

    @property
    def thrust_coeff_n_s2(self) -> float:
        return self._b

    def add(self, fault: Fault) -> None:
        self.faults.append(fault)
        self.table = np.vstack([self.table, fault_row(fault)[None, :]])
        self._index_edges()
        self.version += 1

    def remove(self, pred: Callable[[Fault], bool]) -> None:
        keep = [k for k, f in enumerate(self.faults) if not pred(f)]
        self.faults = [self.faults[k] for k in keep]
        self.table = np.ascontiguousarray(self.table[keep])
        self._index_edges()
        self.version += 1

    def _index_edges(self) -> None:
        # sorted window edges: edges() answers "none in (t_prev, t]" with one bisect per tick
        self._edge_times_s = sorted([f.start_s for f in self.faults]
                                    + [f.end_s for f in self.faults if f.end_s is not None])

    def any_active(self, t_s: float) -> bool:
        """Whether any fault acts at ``t_s``. When none does, :meth:`apply` returns the healthy
        ω² and no offsets, so a caller may skip it (a stuck rotor's frozen ω² lives only inside
        its one window)."""
        for f in self.faults:
            if t_s >= f.start_s and (f.end_s is None or t_s < f.end_s):
                return True
        return False

    def describe(self, k: int) -> str:
        f = self.faults[k]
        where = f"rotor {f.rotor}" if f.target == "rotor" else f.target
        return f"{f.kind} on {where}, {f.waveform} amplitude {f.amplitude:g}"

    def apply_into(self, t_s: float, w2: np.ndarray, chan: np.ndarray) -> None:
        """In place: ``w2`` healthy ω² → effective; ``chan`` (4) ← the channel offsets."""
        apply_faults(self.table, len(self.faults), t_s, w2, self._b, self.mix, chan, self._prod)

    def apply(self, t_s: float, omega_sq_healthy: Sequence[float]
              ) -> tuple[list[float], tuple[float, float, float, float]]:
        """(effective ω², channel offsets) for the healthy ω² at ``t_s``."""
        w2 = np.array(omega_sq_healthy, dtype=np.float64)
        chan = np.zeros(4)
        self.apply_into(t_s, w2, chan)
        c = chan.tolist()
        out: list[float] = w2.tolist()
        return out, (c[0], c[1], c[2], c[3])

    def edges(self, t_prev_s: float, t_s: float) -> list[tuple[str, int]]:
        """('fault_start' | 'fault_end', fault index) for windows crossed in (t_prev, t]."""
        et = self._edge_times_s
        k0 = bisect.bisect_right(et, t_prev_s)
        if k0 == len(et) or et[k0] > t_s:
            return []
        out: list[tuple[str, int]] = []
        for k, f in enumerate(self.faults):
            if t_prev_s < f.start_s <= t_s:
                out.append(("fault_start", k))
            if f.end_s is not None and t_prev_s < f.end_s <= t_s:
                out.append(("fault_end", k))
        return out
