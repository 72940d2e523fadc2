"""Band-limited white noise (Simulink's block, §5.1.3) for sensors and actuators.

Owns: :class:`NoiseConfig` (powers per measured output and per U channel, sample time),
:class:`BandLimitedNoise`, a zero-order-held Gaussian sequence of std ``sqrt(P/Ts)``, and its
schedule (:data:`DUE_SLACK_S`, :func:`next_sample_s`: compiled, the batched simulator runs it too).
Must not touch: the global numpy random state (a seeded ``np.random.Generator`` is passed in),
the dynamics, I/O.

Why blocks: drawing one normal at a time from a Generator costs ~1 µs; a block of a few
thousand turned into a Python list costs ~20 ns per sample, which keeps the step fast.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.model.config import require
from companion.model.jit import jit

_BLOCK = 4096

#: a sample instant counts as reached this early [s]: tick times and sample instants are
#: separately rounded multiples of their periods, so an instant may lie an ulp after its tick
DUE_SLACK_S = 1e-12
#: slack in counting the whole sample periods up to t [periods], for the same rounding
PERIOD_SLACK = 1e-9


@jit(exact=True, inline=True, aot="f8(f8, f8)")
def next_sample_s(t_s: float, sample_time_s: float) -> float:
    """The first sample instant after the one drawn at ``t_s``."""
    return (math.floor(t_s / sample_time_s + PERIOD_SLACK) + 1.0) * sample_time_s

Vec3 = tuple[float, float, float]
Vec4 = tuple[float, float, float, float]


@dataclass(frozen=True)
class NoiseConfig:
    """Noise powers P (std = sqrt(P / sample_time_s)). All zero = no noise, no draws."""

    sample_time_s: float = 0.01
    pos_power: Vec3 = (0.0, 0.0, 0.0)
    vel_power: Vec3 = (0.0, 0.0, 0.0)
    euler_power: Vec3 = (0.0, 0.0, 0.0)
    rates_power: Vec3 = (0.0, 0.0, 0.0)
    #: actuator disturbance on U = (U_T, U_phi, U_theta, U_psi) as it acts on the body
    actuator_power: Vec4 = (0.0, 0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        require(self.sample_time_s > 0.0, "sample_time_s", "must be > 0")
        for name in ("pos_power", "vel_power", "euler_power", "rates_power", "actuator_power"):
            for i, v in enumerate(getattr(self, name)):
                require(v >= 0.0, f"{name}[{i}]", f"a noise power must be >= 0, got {v}")

    @property
    def sensor_power(self) -> tuple[float, ...]:
        return self.pos_power + self.vel_power + self.euler_power + self.rates_power

    @property
    def has_sensor_noise(self) -> bool:
        return any(p > 0.0 for p in self.sensor_power)

    @property
    def has_actuator_noise(self) -> bool:
        return any(p > 0.0 for p in self.actuator_power)


class BandLimitedNoise:
    """Independent channels, each held for ``sample_time_s`` (one new sample per period)."""

    def __init__(self, rng: np.random.Generator, powers: tuple[float, ...], sample_time_s: float) -> None:
        self._rng = rng
        self._std = tuple(math.sqrt(p / sample_time_s) for p in powers)
        self._n = len(powers)
        #: the current block of standard normal draws, as an array (the compiled ticks read it)
        #: and as a list (``at`` reads it, ~20 ns per sample against ~100 ns from the array)
        self.block = np.zeros(0)
        self._buf: list[float] = []
        #: draws of ``block`` used so far
        self.pos = 0
        self.sample_time_s = sample_time_s
        self.value: tuple[float, ...] = (0.0,) * self._n
        #: the next sample instant [s]: ``at`` draws when t reaches it
        self.next_due_s = 0.0

    @property
    def std(self) -> tuple[float, ...]:
        """Each channel's standard deviation, sqrt(P / sample_time_s)."""
        return self._std

    def draw_block(self) -> None:
        """The next block of draws from the generator; ``at`` calls this when the block is used
        up, and so does whoever consumes ``block`` in its place (the same draws in the same order)."""
        self.block = self._rng.standard_normal(_BLOCK * self._n)
        self._buf = self.block.tolist()
        self.pos = 0

    def at(self, t_s: float) -> tuple[float, ...]:
        """The held value at sim time t (a new draw each time t passes a sample instant)."""
        if t_s + DUE_SLACK_S >= self.next_due_s:
            n = self._n
            if self.pos + n > len(self._buf):
                self.draw_block()
            b = self._buf
            k = self.pos
            self.value = tuple(self._std[i] * b[k + i] for i in range(n))
            self.pos = k + n
            self.next_due_s = next_sample_s(t_s, self.sample_time_s)
        return self.value
