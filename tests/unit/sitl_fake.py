"""A small stand-in for ``sitl.sim.Simulator`` for unit tests of modes, commands and params.

It records what the autopilot asks (targets, trajectories, faults) and lets a test move the
vehicle by hand; no physics.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any


@dataclass
class FakeState:
    pos_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    vel_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    euler_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rates_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass
class FakeSim:
    n_rotors: int = 4
    armed: bool = False
    on_ground: bool = True
    crashed: bool = False
    time_s: float = 0.0
    state: FakeState = field(default_factory=FakeState)
    targets: list[Any] = field(default_factory=list)
    trajectory: Any = None
    faults: list[Any] = field(default_factory=list)
    cleared: list[int | None] = field(default_factory=list)
    engine_mul: list[float] = field(default_factory=lambda: [1.0] * 4)

    def arm(self) -> None:
        self.armed = True

    def disarm(self) -> None:
        self.armed = False

    def set_target(self, t: Any) -> None:
        self.targets.append(t)

    def set_trajectory(self, traj: Any) -> None:
        self.trajectory = traj

    def add_fault(self, f: Any) -> None:
        self.faults.append(f)

    def clear_faults(self, rotor: int | None = None) -> None:
        self.cleared.append(rotor)
        self.faults = [f for f in self.faults if rotor is not None and f.rotor != rotor]

    def fly_to(self, z_m: float) -> None:
        self.on_ground = z_m <= 0.0
        self.state = FakeState(pos_m=(self.state.pos_m[0], self.state.pos_m[1], z_m))


def target(pos: Any, vel: Any, yaw: float) -> tuple[Any, Any, float]:
    return (pos, vel, yaw)
