"""companion.model.frames: every conversion against vectors worked out by hand.

The maps are their own inverses, so a round trip cannot catch a wrong sign: each case here says
what the numbers mean physically (which way is north, up, nose-down, a turn to the left), and the
components differ in size so that a swapped axis fails too. The last tests tie the Euler-angle
maps to the vector maps: the same attitude must rotate the same body vector to the same world
vector in either convention, and the paper's eq. 1 must hold in the model frames as printed.
"""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.model import frames

Vec3 = tuple[float, float, float]
Mat3 = tuple[Vec3, Vec3, Vec3]


# -- world frame: NWU (model) <-> NED (MAVLink) ----------------------------------------------------
@pytest.mark.parametrize("nwu,ned", [
    # 1 m north, 2 m west, 10 m up: north stays, west is minus east, up is minus down
    ((1.0, 2.0, 10.0), (1.0, -2.0, -10.0)),
    # 3 m south, 4 m east, 5 m below the origin
    ((-3.0, -4.0, -5.0), (-3.0, 4.0, 5.0)),
    # climbing at 1.5 m/s while flying east at 0.5 m/s (velocities convert alike)
    ((0.0, -0.5, 1.5), (0.0, 0.5, -1.5)),
])
def test_nwu_to_ned_and_back(nwu: Vec3, ned: Vec3) -> None:
    assert frames.nwu_to_ned(nwu) == ned
    assert frames.ned_to_nwu(ned) == nwu


def test_ned_to_nwu_of_a_local_position_ned() -> None:
    # LOCAL_POSITION_NED of a vehicle 7 m north, 8 m east, z = -9 (9 m above the origin)
    assert frames.ned_to_nwu((7.0, 8.0, -9.0)) == (7.0, -8.0, 9.0)


# -- body frame: FLU (model) <-> FRD (MAVLink) ---------------------------------------------------
@pytest.mark.parametrize("flu,frd", [
    # rolling right (right wing down) is +p in both; pitching nose down is +q in FLU (about +y =
    # left), -q in FRD (about +y = right); turning left (counter-clockwise seen from above) is +r
    # in FLU (about up), -r in FRD (about down)
    ((0.1, 0.2, 0.3), (0.1, -0.2, -0.3)),
    # a force 1 N forward, 2 N to the right, 3 N down
    ((1.0, -2.0, -3.0), (1.0, 2.0, 3.0)),
])
def test_flu_to_frd_and_back(flu: Vec3, frd: Vec3) -> None:
    assert frames.flu_to_frd(flu) == frd
    assert frames.frd_to_flu(frd) == flu


# -- Euler angles ---------------------------------------------------------------------------------
@pytest.mark.parametrize("model,mavlink", [
    # right wing down 0.1 rad is roll +0.1 in both; model pitch +0.2 (nose down: accelerates +x)
    # is MAVLink pitch -0.2; model yaw +0.3 (left of north) is MAVLink yaw -0.3
    ((0.1, 0.2, 0.3), (0.1, -0.2, -0.3)),
    # facing west: model psi +π/2 (counter-clockwise from north), MAVLink yaw -π/2 (270°)
    ((0.0, 0.0, math.pi / 2), (0.0, 0.0, -math.pi / 2)),
    # facing south: π in both (angles are wrapped to (-π, π])
    ((0.0, 0.0, math.pi), (0.0, 0.0, math.pi)),
    # 3.0 rad left of north (a little west of south) is MAVLink yaw -3.0 (clockwise-negative)
    ((-0.05, -0.15, 3.0), (-0.05, 0.15, -3.0)),
])
def test_euler_model_to_mavlink_and_back(model: Vec3, mavlink: Vec3) -> None:
    assert frames.euler_model_to_mavlink(*model) == pytest.approx(mavlink, abs=1e-15)
    assert frames.euler_mavlink_to_model(*mavlink) == pytest.approx(model, abs=1e-15)


def test_euler_model_to_mavlink_wraps_yaw() -> None:
    # 2.5π left of north is π/2 left of north (west): MAVLink -π/2
    assert frames.euler_model_to_mavlink(0.0, 0.0, 2.5 * math.pi)[2] == pytest.approx(-math.pi / 2)
    assert frames.euler_mavlink_to_model(0.0, 0.0, -2.5 * math.pi)[2] == pytest.approx(math.pi / 2)


@pytest.mark.parametrize("heading_deg,psi", [
    (0.0, 0.0),                 # north
    (90.0, -math.pi / 2),       # east: clockwise in NED is counter-clockwise-negative in NWU
    (180.0, math.pi),           # south
    (270.0, math.pi / 2),       # west
    (-90.0, math.pi / 2),       # west, given as a negative heading
])
def test_yaw_mavlink_to_model(heading_deg: float, psi: float) -> None:
    assert frames.yaw_mavlink_to_model(math.radians(heading_deg)) == pytest.approx(psi, abs=1e-15)


@given(st.floats(-3.1, 3.1))
def test_yaw_mavlink_to_model_is_the_euler_maps_yaw(yaw: float) -> None:
    assert frames.yaw_mavlink_to_model(yaw) == frames.euler_mavlink_to_model(0.0, 0.0, yaw)[2]


@pytest.mark.parametrize("angle,wrapped", [
    (0.0, 0.0),
    (math.pi, math.pi),
    (-math.pi, math.pi),             # the interval is (-π, π]
    (3 * math.pi, math.pi),
    (2 * math.pi, 0.0),
    (-math.pi / 2, -math.pi / 2),
    (3.5 * math.pi, -math.pi / 2),
    (-2.5 * math.pi, -math.pi / 2),
    (-math.pi + 1e-9, -math.pi + 1e-9),
])
def test_wrap_pi(angle: float, wrapped: float) -> None:
    assert frames.wrap_pi(angle) == pytest.approx(wrapped, abs=1e-12)


# -- the Euler maps agree with the vector maps ---------------------------------------------------
def rotation_zyx(phi: float, theta: float, psi: float) -> Mat3:
    """Body → world rotation of ZYX Euler angles: Rz(psi) Ry(theta) Rx(phi)."""
    cf, sf, ct, st_, cp, sp = (math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta),
                               math.cos(psi), math.sin(psi))
    return ((ct * cp, sf * st_ * cp - cf * sp, cf * st_ * cp + sf * sp),
            (ct * sp, sf * st_ * sp + cf * cp, cf * st_ * sp - sf * cp),
            (-st_, sf * ct, cf * ct))


def apply(r: Mat3, v: Vec3) -> Vec3:
    return (r[0][0] * v[0] + r[0][1] * v[1] + r[0][2] * v[2],
            r[1][0] * v[0] + r[1][1] * v[1] + r[1][2] * v[2],
            r[2][0] * v[0] + r[2][1] * v[1] + r[2][2] * v[2])


angles = st.tuples(st.floats(-1.5, 1.5), st.floats(-1.5, 1.5), st.floats(-3.1, 3.1))
vectors = st.tuples(st.floats(-10, 10), st.floats(-10, 10), st.floats(-10, 10))


@given(angles, vectors)
def test_one_attitude_rotates_alike_in_both_conventions(model: Vec3, body_flu: Vec3) -> None:
    world_nwu = apply(rotation_zyx(*model), body_flu)
    world_ned = apply(rotation_zyx(*frames.euler_model_to_mavlink(*model)), frames.flu_to_frd(body_flu))
    assert frames.ned_to_nwu(world_ned) == pytest.approx(world_nwu, abs=1e-9)


def test_paper_eq1_positive_pitch_accelerates_north() -> None:
    # eq. 1: m ẍ = u_z (cφ sθ cψ + sφ sψ): thrust along body +z (up), pitched nose down by θ > 0
    # facing north, pushes the vehicle north (+x) and, in MAVLink, the pitch reads negative.
    theta = 0.2
    thrust_world = apply(rotation_zyx(0.0, theta, 0.0), (0.0, 0.0, 1.0))
    assert thrust_world == pytest.approx((math.sin(theta), 0.0, math.cos(theta)))
    assert frames.euler_model_to_mavlink(0.0, theta, 0.0)[1] == pytest.approx(-theta)


@given(angles)
def test_euler_round_trip(model: Vec3) -> None:
    back = frames.euler_mavlink_to_model(*frames.euler_model_to_mavlink(*model))
    assert back == pytest.approx(model, abs=1e-12)
