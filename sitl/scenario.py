"""Scenario files: TOML → a frozen :class:`Scenario`, validated before anything runs.

Owns: the scenario schema (vehicle, rates, initial state, trajectory, controller and its gains,
faults, noise, duration, seed) and its cross-field checks (rates divide the physics rate, faults
name existing rotors, noise sample times are whole ticks). Errors are
:class:`companion.model.config.ConfigError` naming the dotted field, e.g. ``faults[0].rotor``.
Must not touch: running anything (that is :mod:`sitl.sim` / :mod:`sitl.offline`), I/O beyond
reading the file.

The ``[vehicle]`` table names a shipped profile or a profile file (``profile = "pelican"``)
and may override any profile field (``mass_kg = 1.2``); the merged table is validated as a
:class:`companion.model.vehicle.VehicleProfile`, so ``mass_kg = -1`` fails as ``vehicle.mass_kg``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from companion.model.config import ConfigError, from_mapping, read_toml, require
from companion.model.vehicle import PROFILE_DIR, VehicleProfile
from sitl.control import Compensation, ControlConfig
from sitl.faults import Fault
from sitl.noise import NoiseConfig
from sitl.rotor_loss import RotorLossConfig
from sitl.trajectory import TrajectoryConfig

Vec3 = tuple[float, float, float]

SCENARIO_DIR = Path(__file__).with_name("scenarios")
#: a period given in seconds is a whole number of ticks when within this many ticks of one
WHOLE_TICKS_TOL = 1e-6


class ScenarioError(ConfigError):
    """A scenario is inconsistent across fields (kept a ConfigError so callers catch one type)."""


@dataclass(frozen=True)
class Rates:
    """Integer tick rates: control and output rates must divide the physics rate."""

    physics_hz: int = 1000
    control_hz: int = 500
    output_hz: int = 100
    integrator: Literal["rk4", "rk2"] = "rk4"

    def __post_init__(self) -> None:
        require(self.physics_hz > 0, "physics_hz", f"must be > 0, got {self.physics_hz}")
        for name in ("control_hz", "output_hz"):
            v = getattr(self, name)
            require(v > 0, name, f"must be > 0, got {v}")
            require(self.physics_hz % v == 0, name,
                    f"{v} Hz does not divide physics_hz = {self.physics_hz} Hz")

    @property
    def dt_s(self) -> float:
        return 1.0 / self.physics_hz


@dataclass(frozen=True)
class InitialState:
    """Where the run starts. ``hover_rotors`` spins the motors up to hover speed (airborne starts);
    a start at z <= 0 is on the ground."""

    pos_m: Vec3 = (0.0, 0.0, 10.0)
    vel_m_s: Vec3 = (0.0, 0.0, 0.0)
    euler_rad: Vec3 = (0.0, 0.0, 0.0)
    rates_rad_s: Vec3 = (0.0, 0.0, 0.0)
    armed: bool = True
    hover_rotors: bool = True

    def __post_init__(self) -> None:
        require(self.pos_m[2] >= 0.0, "pos_m[2]", "must be >= 0 (the ground is z = 0)")


@dataclass(frozen=True)
class ContactConfig:
    """Ground contact: a touchdown faster or more tilted than these is a crash."""

    crash_speed_m_s: float = 1.0
    crash_tilt_rad: float = 0.5235987755982988  # 30°

    def __post_init__(self) -> None:
        require(self.crash_speed_m_s > 0.0, "crash_speed_m_s", "must be > 0")
        require(0.0 < self.crash_tilt_rad < 3.2, "crash_tilt_rad", "must be in (0, π]")


@dataclass(frozen=True)
class Scenario:
    vehicle: VehicleProfile
    name: str = "unnamed"
    description: str = ""
    duration_s: float = 60.0
    seed: int = 0
    controller: Literal["normal", "pftc"] = "normal"
    rates: Rates = field(default_factory=Rates)
    initial: InitialState = field(default_factory=InitialState)
    trajectory: TrajectoryConfig = field(default_factory=TrajectoryConfig)
    control: ControlConfig = field(default_factory=ControlConfig)
    faults: tuple[Fault, ...] = ()
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    compensation: Compensation = field(default_factory=Compensation)
    contact: ContactConfig = field(default_factory=ContactConfig)
    #: per-rotor PWM scale like ArduPilot's SIM_ENGINE_MUL; empty = all 1.0
    engine_mul: tuple[float, ...] = ()
    #: the rotor-loss landing's design, and (offline) when its command arrives
    rotor_loss: RotorLossConfig = field(default_factory=RotorLossConfig)

    def __post_init__(self) -> None:
        require(self.duration_s > 0.0, "duration_s", f"must be > 0, got {self.duration_s}")
        require(self.seed >= 0, "seed", "must be >= 0")
        n = self.vehicle.n_rotors
        for i, f in enumerate(self.faults):
            if f.target == "rotor" and f.rotor > n:
                raise ScenarioError(f"faults[{i}].rotor",
                                    f"rotor {f.rotor} does not exist: {self.vehicle.name} has rotors 1..{n}")
        ticks = self.noise.sample_time_s * self.rates.physics_hz
        require(abs(ticks - round(ticks)) < WHOLE_TICKS_TOL and round(ticks) >= 1, "noise.sample_time_s",
                f"must be a whole number of physics ticks (1/{self.rates.physics_hz} s)")
        eff = self.compensation.effectiveness
        require(eff is None or len(eff) == n, "compensation.effectiveness", f"needs {n} entries")
        require(not self.engine_mul or len(self.engine_mul) == n, "engine_mul", f"needs {n} entries")
        for i, m in enumerate(self.engine_mul):
            require(0.0 <= m <= 2.0, f"engine_mul[{i}]", f"must be in [0, 2], got {m}")
        require(self.rotor_loss.command_rotor <= n, "rotor_loss.command_rotor",
                f"{self.vehicle.name} has rotors 1..{n}")

    @property
    def rotor_loss_command_s(self) -> float | None:
        """When the offline runner commands the rotor-loss mode (None: never)."""
        rl = self.rotor_loss
        starts = tuple(f.start_s for f in self.faults if f.target == "rotor" and f.rotor == rl.command_rotor)
        return rl.command_time_s(starts)

    @property
    def n_ticks(self) -> int:
        return round(self.duration_s * self.rates.physics_hz)

    def replace(self, **changes: Any) -> Scenario:
        """A copy with fields changed (validation runs again)."""
        return dataclasses.replace(self, **changes)


def _profile_table(vehicle: Mapping[str, Any]) -> dict[str, Any]:
    """The profile's own TOML table updated with the scenario's overrides."""
    table = dict(vehicle)
    ref = table.pop("profile", "pelican")
    if not isinstance(ref, str):
        raise ConfigError("vehicle.profile", "must be a profile name or a path to a profile TOML")
    p = Path(ref)
    if p.suffix != ".toml":
        p = PROFILE_DIR / f"{ref}.toml"
        if not p.exists():
            shipped = ", ".join(sorted(x.stem for x in PROFILE_DIR.glob("*.toml")))
            raise ConfigError("vehicle.profile", f"no profile named {ref!r} (shipped: {shipped})")
    base = read_toml(p)
    base.update(table)
    return base


def scenario_from_mapping(data: Mapping[str, Any]) -> Scenario:
    d = dict(data)
    vehicle = d.get("vehicle", {})
    if not isinstance(vehicle, Mapping):
        raise ConfigError("vehicle", "must be a table (profile = \"pelican\" plus overrides)")
    d["vehicle"] = _profile_table(vehicle)
    return from_mapping(Scenario, d)


def resolve_path(name_or_path: str | Path) -> Path:
    """A path as given, or a shipped scenario by name (``scenario1_f2``)."""
    p = Path(name_or_path)
    if p.exists() or p.suffix == ".toml":
        return p
    return SCENARIO_DIR / f"{name_or_path}.toml"


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load and validate a scenario file; raises ConfigError naming the bad field."""
    return scenario_from_mapping(read_toml(resolve_path(name_or_path)))


def list_scenarios() -> list[str]:
    return sorted(x.stem for x in SCENARIO_DIR.glob("*.toml"))
