"""Typed samples: what the link yields and the observers, classifier and supervisor consume.

Owns: the :class:`Sample` dataclass (one telemetry frame of the vehicle on the autopilot's clock,
model frames NWU/FLU) and :class:`CommandAck`. Must not touch: pymavlink, sockets, clocks, frame
conversion (the link converts NED/FRD → NWU/FLU with :mod:`companion.model.frames` before building a
sample), or any estimation.

The commanded rotor ω² are what the autopilot sent to its ESCs (actuator outputs through the
profile's PWM map), i.e. before any fault; ``u_cmd`` is ``Mixer.forward`` of them: the U that
healthy rotors would produce once the motors have caught up. The observers apply the motors'
first-order lag themselves, so ``u_cmd`` here is deliberately the unfiltered command.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import TYPE_CHECKING, NamedTuple

if TYPE_CHECKING:
    from companion.model.mixer import Mixer

MS_TO_S = 1e-3

Vec3 = tuple[float, float, float]
Vec4 = tuple[float, float, float, float]


class Sample(NamedTuple):
    """One frame of measured outputs and commanded inputs, model frames (NWU world, FLU body).

    ``on_ground`` / ``armed`` are ``None`` when the link does not know (no EXTENDED_SYS_STATE /
    HEARTBEAT yet); the observers then treat the vehicle as airborne.

    An immutable typed record (a NamedTuple, like :class:`~companion.observers.Estimate`): one
    is built per sample, and a frozen dataclass's ``__init__`` sets each field through
    ``object.__setattr__`` (~2.8 µs for these ten, against ~0.6 µs).
    """

    t_boot_ms: int
    position_m: Vec3
    velocity_m_s: Vec3
    euler_rad: Vec3  # (phi, theta, psi), ZYX, model frame
    rates_rad_s: Vec3  # (p, q, r), body FLU
    omega_sq_cmd_rad2_s2: tuple[float, ...]  # by motor number (index 0 = motor 1)
    u_cmd: Vec4  # Mixer.forward(omega_sq_cmd): (U_T N, U_phi N m, U_theta N m, U_psi N m)
    on_ground: bool | None = None
    armed: bool | None = None
    #: The autopilot reports itself landing or on the ground (EXTENDED_SYS_STATE LANDING /
    #: ON_GROUND); None when it reports no landed state.
    landing_reported: bool | None = None
    #: Each rotor's measured speed [rad/s] by motor number, from the ESCs' telemetry of this frame
    #: (ESC_STATUS.rpm); None when the autopilot reports none.
    rotor_speed_rad_s: tuple[float, ...] | None = None

    @property
    def t_s(self) -> float:
        """``t_boot_ms`` in seconds (the autopilot's clock)."""
        return self.t_boot_ms * MS_TO_S

    @classmethod
    def from_outputs(
        cls,
        t_boot_ms: int,
        position_m: Vec3,
        velocity_m_s: Vec3,
        euler_rad: Vec3,
        rates_rad_s: Vec3,
        omega_sq_cmd_rad2_s2: tuple[float, ...],
        mixer: Mixer,
        on_ground: bool | None = None,
        armed: bool | None = None,
    ) -> Sample:
        """Build a sample, deriving ``u_cmd`` through ``mixer.forward`` (healthy rotors)."""
        w = tuple(float(x) for x in omega_sq_cmd_rad2_s2)
        return cls(t_boot_ms, position_m, velocity_m_s, euler_rad, rates_rad_s, w,
                   mixer.forward(w), on_ground, armed)


class AckResult(Enum):
    """Outcome of a command as the adapter reports it (after its own retries)."""

    ACCEPTED = "accepted"
    REJECTED = "rejected"
    TIMEOUT = "timeout"


@dataclass(frozen=True, slots=True)
class CommandAck:
    """The adapter's answer to a supervisor command, matched by ``command_id``."""

    command_id: int
    result: AckResult
    t_boot_ms: int = 0
