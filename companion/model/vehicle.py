"""Vehicle profiles: mass, inertia, rotor coefficients, geometry and the PWM map.

Owns: the frozen :class:`VehicleProfile` dataclass, its TOML loader and the shipped profiles
(``companion/model/profiles/*.toml``). Must not touch: dynamics or control (that is ``sitl``), I/O
beyond reading the profile file.

Frames: positions are in the body frame FLU (x forward, y left, z up), the frame of the
paper's model. MAVLink's FRD is converted in :mod:`companion.model.frames`, never here.

The actuator variable everywhere is a rotor's squared speed ω² in rad²/s²: thrust is
``b·ω²`` and the reaction (yaw) torque ``-spin·d·ω²``, with ``spin = +1`` for a rotor turning
counter-clockwise seen from above (its reaction torque on the body is clockwise, i.e. -z).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from companion.model.config import ConfigError, from_mapping, read_toml, require
from companion.model.mixer import Mixer

PROFILE_DIR = Path(__file__).with_name("profiles")
#: a thrust expo below this is linear: the quadratic's root formula would divide by ~0
LINEAR_EXPO = 1e-9


@dataclass(frozen=True)
class Rotor:
    """One rotor: its number (as the autopilot numbers motor outputs), position and spin."""

    number: int
    x_m: float
    y_m: float
    direction: Literal["cw", "ccw"]

    @property
    def spin(self) -> int:
        """+1 for counter-clockwise seen from above (angular momentum along +z), -1 for clockwise."""
        return 1 if self.direction == "ccw" else -1


@dataclass(frozen=True)
class PwmMap:
    """PWM ↔ command ↔ thrust fraction, ArduPilot-style (a linear map is the special case).

    ``c = clamp((pwm - pwm_spin_min) / (pwm_spin_max - pwm_spin_min), 0, 1)`` with
    ``pwm_spin_min = min_us + spin_min·(max_us - min_us)`` (likewise max), and the thrust
    fraction ``T/T_max = (1 - thrust_expo)·c + thrust_expo·c²``. Since thrust is ``b·ω²``,
    ``ω² = ω²_max · T/T_max``.
    """

    min_us: float = 1000.0
    max_us: float = 2000.0
    spin_min: float = 0.0
    spin_max: float = 1.0
    thrust_expo: float = 0.0

    def __post_init__(self) -> None:
        require(self.max_us > self.min_us, "pwm.max_us", "must be greater than pwm.min_us")
        require(0.0 <= self.spin_min < self.spin_max <= 1.0, "pwm.spin_min",
                "need 0 <= spin_min < spin_max <= 1")
        require(-1.0 < self.thrust_expo <= 1.0, "pwm.thrust_expo", "must be in (-1, 1]")

    @property
    def pwm_low_us(self) -> float:
        return self.min_us + self.spin_min * (self.max_us - self.min_us)

    @property
    def pwm_high_us(self) -> float:
        return self.min_us + self.spin_max * (self.max_us - self.min_us)

    def pwm_to_thrust_fraction(self, pwm_us: float) -> float:
        c = (pwm_us - self.pwm_low_us) / (self.pwm_high_us - self.pwm_low_us)
        c = 0.0 if c < 0.0 else 1.0 if c > 1.0 else c
        e = self.thrust_expo
        return (1.0 - e) * c + e * c * c

    def thrust_fraction_to_pwm(self, fraction: float) -> float:
        f = 0.0 if fraction < 0.0 else 1.0 if fraction > 1.0 else fraction
        e = self.thrust_expo
        if abs(e) < LINEAR_EXPO:
            c = f
        else:  # solve e c² + (1-e) c - f = 0 for the root in [0, 1]
            c = (-(1.0 - e) + math.sqrt((1.0 - e) ** 2 + 4.0 * e * f)) / (2.0 * e)
        return self.pwm_low_us + c * (self.pwm_high_us - self.pwm_low_us)


@dataclass(frozen=True)
class VehicleProfile:
    """A multirotor's physical parameters. Units are in the field names."""

    name: str
    mass_kg: float
    inertia_kg_m2: tuple[float, float, float]
    rotor_inertia_kg_m2: float
    thrust_coeff_n_s2: float
    drag_coeff_n_m_s2: float
    motor_time_constant_s: float
    rotors: tuple[Rotor, ...]
    gravity_m_s2: float = 9.81
    description: str = ""
    linear_drag_n_s_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    angular_drag_n_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    #: the body's aerodynamic yaw damping, quadratic in the yaw rate: torque ``-c·r·|r|`` [N m s²]
    #: (the arms' form drag; it sets where a vehicle spinning after a rotor loss settles)
    yaw_drag_quadratic_n_m_s2: float = 0.0
    omega_sq_min_frac_hover: float = 0.05
    omega_sq_max_frac_hover: float = 2.0
    pwm: PwmMap = field(default_factory=PwmMap)

    def __post_init__(self) -> None:
        require(self.mass_kg > 0.0, "mass_kg", f"must be > 0, got {self.mass_kg}")
        require(self.gravity_m_s2 > 0.0, "gravity_m_s2", "must be > 0")
        for i, j in enumerate(self.inertia_kg_m2):
            require(j > 0.0, f"inertia_kg_m2[{i}]", f"must be > 0, got {j}")
        require(self.rotor_inertia_kg_m2 >= 0.0, "rotor_inertia_kg_m2", "must be >= 0")
        require(self.thrust_coeff_n_s2 > 0.0, "thrust_coeff_n_s2", "must be > 0")
        require(self.drag_coeff_n_m_s2 >= 0.0, "drag_coeff_n_m_s2", "must be >= 0")
        require(self.motor_time_constant_s >= 0.0, "motor_time_constant_s", "must be >= 0")
        require(len(self.rotors) >= 4, "rotors", f"need at least 4 rotors, got {len(self.rotors)}")
        numbers = [r.number for r in self.rotors]
        require(sorted(numbers) == list(range(1, len(numbers) + 1)), "rotors",
                f"rotor numbers must be 1..{len(numbers)} once each, got {numbers}")
        require(0.0 <= self.omega_sq_min_frac_hover < 1.0, "omega_sq_min_frac_hover", "must be in [0, 1)")
        require(self.omega_sq_max_frac_hover > 1.0, "omega_sq_max_frac_hover",
                "must be > 1 (the vehicle must be able to hover)")
        for k, v in enumerate(self.linear_drag_n_s_m + self.angular_drag_n_m_s):
            require(v >= 0.0, "linear_drag_n_s_m" if k < 3 else "angular_drag_n_m_s", "must be >= 0")
        require(self.yaw_drag_quadratic_n_m_s2 >= 0.0, "yaw_drag_quadratic_n_m_s2", "must be >= 0")

    # -- derived quantities ---------------------------------------------------------------
    @property
    def n_rotors(self) -> int:
        return len(self.rotors)

    @property
    def rotors_by_number(self) -> tuple[Rotor, ...]:
        return tuple(sorted(self.rotors, key=lambda r: r.number))

    @property
    def weight_n(self) -> float:
        return self.mass_kg * self.gravity_m_s2

    @property
    def hover_omega_sq_rad2_s2(self) -> float:
        """ω² per rotor at hover with all rotors equal (ω²_hover = m g / (N b))."""
        return self.weight_n / (self.n_rotors * self.thrust_coeff_n_s2)

    @property
    def omega_sq_max_rad2_s2(self) -> float:
        return self.omega_sq_max_frac_hover * self.hover_omega_sq_rad2_s2

    @property
    def omega_sq_min_rad2_s2(self) -> float:
        return self.omega_sq_min_frac_hover * self.hover_omega_sq_rad2_s2

    @property
    def max_total_thrust_n(self) -> float:
        return self.n_rotors * self.thrust_coeff_n_s2 * self.omega_sq_max_rad2_s2

    @property
    def arm_length_m(self) -> float:
        """Mean rotor distance from the centre of mass."""
        return sum(math.hypot(r.x_m, r.y_m) for r in self.rotors) / self.n_rotors

    @property
    def max_tolerable_thrust_fault_n(self) -> float:
        """A sustained collective thrust offset beyond this cannot be compensated.

        A loss larger than T_max - m g leaves too little thrust to hover; a gain larger than
        m g cannot be cancelled because rotors cannot push down. So min(m g, T_max - m g).
        """
        return min(self.weight_n, self.max_total_thrust_n - self.weight_n)

    def pwm_to_omega_sq(self, pwm_us: float) -> float:
        return self.omega_sq_max_rad2_s2 * self.pwm.pwm_to_thrust_fraction(pwm_us)

    def omega_sq_to_pwm(self, omega_sq_rad2_s2: float) -> float:
        return self.pwm.thrust_fraction_to_pwm(omega_sq_rad2_s2 / self.omega_sq_max_rad2_s2)

    def mixer(self, effectiveness: tuple[float, ...] | None = None) -> Mixer:
        return Mixer(self, effectiveness)


def load_profile(name_or_path: str | Path) -> VehicleProfile:
    """Load a shipped profile by name (``pelican``) or a profile TOML by path."""
    p = Path(name_or_path)
    if p.suffix != ".toml" and not p.exists():
        p = PROFILE_DIR / f"{name_or_path}.toml"
        if not p.exists():
            shipped = ", ".join(sorted(x.stem for x in PROFILE_DIR.glob("*.toml")))
            raise ConfigError("vehicle", f"no profile named {name_or_path!r} (shipped: {shipped})")
    return profile_from_mapping(read_toml(p))


def profile_from_mapping(data: dict[str, object], prefix: str = "") -> VehicleProfile:
    return from_mapping(VehicleProfile, data, prefix)


def list_profiles() -> list[str]:
    return sorted(x.stem for x in PROFILE_DIR.glob("*.toml"))
