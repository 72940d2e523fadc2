"""The one place where MAVLink's NED/FRD meets the paper's z-up model.

Owns: conversions between the model frames and MAVLink's. Must not touch: I/O.

Model (the paper's eq. 1): world frame NWU (x north, y west, z up), body frame FLU (x forward,
y left, z up), ZYX Euler angles (phi, theta, psi). With these, eq. 1's
``m ẍ = u_z (cφ sθ cψ + sφ sψ)`` holds as printed: positive pitch theta accelerates +x.
MAVLink: world NED, body FRD. NWU→NED and FLU→FRD are both a rotation by 180° about x, so:

    x_ned = x,   y_ned = -y,   z_ned = -z          (same for velocities)
    roll_frd = phi,   pitch_frd = -theta,   yaw_frd = -psi
    p_frd = p,   q_frd = -q,   r_frd = -r          (body rates)

and each map is its own inverse.
"""

from __future__ import annotations

import math

Vec3 = tuple[float, float, float]


def nwu_to_ned(v: Vec3) -> Vec3:
    """Position or velocity, model world frame → MAVLink NED (self-inverse)."""
    return (v[0], -v[1], -v[2])


ned_to_nwu = nwu_to_ned


def flu_to_frd(v: Vec3) -> Vec3:
    """Body-frame vector (rates, forces) FLU → FRD (self-inverse)."""
    return (v[0], -v[1], -v[2])


frd_to_flu = flu_to_frd


def euler_model_to_mavlink(phi: float, theta: float, psi: float) -> Vec3:
    """(phi, theta, psi) of the model → (roll, pitch, yaw) as in MAVLink ATTITUDE, yaw wrapped to (-π, π]."""
    return (phi, -theta, wrap_pi(-psi))


def euler_mavlink_to_model(roll: float, pitch: float, yaw: float) -> Vec3:
    return (roll, -pitch, wrap_pi(-yaw))


def yaw_mavlink_to_model(yaw_rad: float) -> float:
    """MAVLink yaw/heading (NED, clockwise from north seen from above) → model psi, wrapped."""
    return wrap_pi(-yaw_rad)


def wrap_pi(a: float) -> float:
    """Wrap an angle to (-π, π]."""
    a = math.fmod(a + math.pi, 2.0 * math.pi)
    if a <= 0.0:
        a += 2.0 * math.pi
    return a - math.pi
