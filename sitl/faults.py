"""Faults as data and their application to the rotors and the generalized input.

Owns: the :class:`Fault` record (target, kind, waveform, window), the waveforms, the
null model :class:`NoFault` and :class:`FaultSet`, which maps the healthy rotor ω² (after the
motor lag) to the effective ω² and the channel offsets that act on the body.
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

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal, Protocol

from companion.config import require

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


#: healthy rotors' U for given ω² (``Mixer.forward``)
ForwardFn = Callable[[Any], tuple[float, float, float, float]]


class FaultModel(Protocol):
    """Maps healthy rotor ω² to what acts on the body at time t."""

    def apply(
        self, t_s: float, omega_sq_healthy: Sequence[float], forward: ForwardFn
    ) -> tuple[list[float], tuple[float, float, float, float]]: ...

    def edges(self, t_prev_s: float, t_s: float) -> list[tuple[str, int]]: ...



_ZERO4 = (0.0, 0.0, 0.0, 0.0)


class NoFault:
    """The null fault model: effective = healthy, no channel offsets."""

    def apply(
        self, t_s: float, omega_sq_healthy: Sequence[float], forward: ForwardFn
    ) -> tuple[list[float], tuple[float, float, float, float]]:
        return list(omega_sq_healthy), _ZERO4

    def edges(self, t_prev_s: float, t_s: float) -> list[tuple[str, int]]:
        return []


class FaultSet:
    """Several faults, applied in list order (rotor faults first, then channel faults).

    Holds the only mutable fault state: the ω² a ``stuck`` rotor froze at (keyed by the fault
    object, so adding or removing other faults does not unfreeze it). An empty set is the
    :class:`NoFault` behaviour.
    """

    def __init__(self, faults: Sequence[Fault], thrust_coeff_n_s2: float) -> None:
        self.faults: list[Fault] = list(faults)
        self._b = thrust_coeff_n_s2
        self._stuck: dict[int, float] = {}

    def add(self, fault: Fault) -> None:
        self.faults.append(fault)

    def remove(self, pred: Callable[[Fault], bool]) -> None:
        keep = [f for f in self.faults if not pred(f)]
        alive = {id(f) for f in keep}
        self._stuck = {k: v for k, v in self._stuck.items() if k in alive}
        self.faults = keep

    def describe(self, k: int) -> str:
        f = self.faults[k]
        where = f"rotor {f.rotor}" if f.target == "rotor" else f.target
        return f"{f.kind} on {where}, {f.waveform} amplitude {f.amplitude:g}"

    def apply(
        self, t_s: float, omega_sq_healthy: Sequence[float], forward: ForwardFn
    ) -> tuple[list[float], tuple[float, float, float, float]]:
        w = list(omega_sq_healthy)
        chan_faults: list[tuple[int, Fault, float]] = []
        for f in self.faults:
            if not f.active(t_s):
                self._stuck.pop(id(f), None)
                continue
            a = f.value(t_s)
            if f.target != "rotor":
                chan_faults.append((CHANNELS.index(f.target), f, a))
                continue
            i = f.rotor - 1
            if f.kind == "omega_sq_offset":
                w[i] = max(0.0, w[i] + a)
            elif f.kind == "offset":
                w[i] = max(0.0, w[i] + a / self._b)
            elif f.kind == "loe":
                w[i] = max(0.0, (1.0 - a) * w[i])
            elif f.kind == "total_loss":
                w[i] = 0.0
            else:  # stuck: frozen at the output it had when the fault began
                w[i] = self._stuck.setdefault(id(f), w[i])
        if not chan_faults:
            return w, _ZERO4
        off = [0.0, 0.0, 0.0, 0.0]
        produced: tuple[float, float, float, float] | None = None
        for ch, f, a in chan_faults:
            if f.kind == "offset":
                off[ch] += a
            else:  # loe on a channel: that channel delivers (1 - a) of what the rotors make
                if produced is None:
                    produced = forward(w)
                off[ch] -= a * produced[ch]
        return w, (off[0], off[1], off[2], off[3])

    def edges(self, t_prev_s: float, t_s: float) -> list[tuple[str, int]]:
        """('fault_start' | 'fault_end', fault index) for windows crossed in (t_prev, t]."""
        out: list[tuple[str, int]] = []
        for k, f in enumerate(self.faults):
            if t_prev_s < f.start_s <= t_s:
                out.append(("fault_start", k))
            if f.end_s is not None and t_prev_s < f.end_s <= t_s:
                out.append(("fault_end", k))
        return out
