"""Reference trajectories r(t): hover at a point, timed waypoints, the §5.2 rectangle.

Owns: :class:`TrajectoryConfig` (the scenario's ``[trajectory]`` table),
:class:`Trajectory`, a piecewise-linear path in time with its velocity as feedforward, and its
law as one compiled kernel (:func:`reference_at`, exact: the Simulator through
:meth:`Trajectory.at` and the batched simulator both run it).
Must not touch: the controller, the simulator, I/O. Frame: model NWU, metres, seconds.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from companion.model.config import require
from companion.model.jit import jit
from sitl.control import Reference

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class Waypoint:
    t_s: float
    pos_m: Vec3
    yaw_rad: float = 0.0


@dataclass(frozen=True)
class TrajectoryConfig:
    """``hover`` holds ``pos_m``; ``waypoints`` interpolates ``waypoints`` (times from 0);
    ``rectangle`` flies ``side_m`` × ``side_m`` at ``pos_m``'s height starting at ``pos_m``,
    holding ``hold_s`` at the start and the end, the four legs taking the rest of ``duration_s``.
    """

    kind: Literal["hover", "waypoints", "rectangle"] = "hover"
    pos_m: Vec3 = (0.0, 0.0, 10.0)
    yaw_rad: float = 0.0
    waypoints: tuple[Waypoint, ...] = ()
    side_m: float = 15.0
    duration_s: float = 300.0
    hold_s: float = 30.0

    def __post_init__(self) -> None:
        if self.kind == "waypoints":
            require(len(self.waypoints) >= 1, "waypoints", "need at least one waypoint")
            ts = [w.t_s for w in self.waypoints]
            require(all(b > a for a, b in zip(ts, ts[1:], strict=False)), "waypoints",
                    "times must increase strictly")
            require(ts[0] >= 0.0, "waypoints[0].t_s", "must be >= 0")
        if self.kind == "rectangle":
            require(self.side_m > 0.0, "side_m", "must be > 0")
            require(self.duration_s > 2.0 * self.hold_s >= 0.0, "duration_s", "must exceed 2 * hold_s")

    def build(self) -> Trajectory:
        if self.kind == "hover":
            return Trajectory([Waypoint(0.0, self.pos_m, self.yaw_rad)])
        if self.kind == "waypoints":
            return Trajectory(list(self.waypoints))
        return rectangle(self.pos_m, self.side_m, self.duration_s, self.hold_s, self.yaw_rad)


def rectangle(
    start_m: Vec3, side_m: float, duration_s: float, hold_s: float, yaw_rad: float = 0.0
) -> Trajectory:
    """§5.2: a square of ``side_m`` flown north, west, south, east back to the start."""
    x0, y0, z0 = start_m
    leg = (duration_s - 2.0 * hold_s) / 4.0
    corners = [(x0, y0), (x0 + side_m, y0), (x0 + side_m, y0 + side_m), (x0, y0 + side_m), (x0, y0)]
    wps = [Waypoint(0.0, (x0, y0, z0), yaw_rad)]
    for k, (cx, cy) in enumerate(corners):
        wps.append(Waypoint(hold_s + k * leg, (cx, cy, z0), yaw_rad))
    wps.append(Waypoint(duration_s, (x0, y0, z0), yaw_rad))
    return Trajectory(wps)


@jit(exact=True, inline=True,
     aot="Tuple((f8, f8, f8, f8, f8, f8, f8, i8))(f8, f8[::1], f8[:, ::1], f8[::1], i8)")
def reference_at(t_s: float, times_s: np.ndarray, pos_m: np.ndarray, yaw_rad: np.ndarray,
                 k: int) -> tuple[float, float, float, float, float, float, float, int]:
    """r(t) of the waypoints (``times_s`` (N,), ``pos_m`` (N, 3), ``yaw_rad`` (N,)): position,
    velocity (feedforward), yaw, and the segment it lies in. ``k`` is the segment of the last
    call (a hint: searched forward from it, from 0 when ``t_s`` went back before it). Before the
    first point it holds the first, after the last the last, with zero velocity."""
    n = times_s.shape[0]
    if t_s <= times_s[0] or n == 1:
        return pos_m[0, 0], pos_m[0, 1], pos_m[0, 2], 0.0, 0.0, 0.0, yaw_rad[0], k
    if t_s >= times_s[n - 1]:
        return pos_m[n - 1, 0], pos_m[n - 1, 1], pos_m[n - 1, 2], 0.0, 0.0, 0.0, yaw_rad[n - 1], k
    if k > n - 2 or times_s[k] > t_s:
        k = 0
    while times_s[k + 1] <= t_s:
        k += 1
    span = times_s[k + 1] - times_s[k]
    s = (t_s - times_s[k]) / span
    ax, ay, az = pos_m[k, 0], pos_m[k, 1], pos_m[k, 2]
    bx, by, bz = pos_m[k + 1, 0], pos_m[k + 1, 1], pos_m[k + 1, 2]
    return (ax + s * (bx - ax), ay + s * (by - ay), az + s * (bz - az), (bx - ax) / span,
            (by - ay) / span, (bz - az) / span, yaw_rad[k] + s * (yaw_rad[k + 1] - yaw_rad[k]), k)


class Trajectory:
    """Piecewise-linear in time; before the first point it holds the first, after the last the last."""

    def __init__(self, waypoints: list[Waypoint]) -> None:
        if not waypoints:
            raise ValueError("a trajectory needs at least one waypoint")
        self.waypoints = waypoints
        #: the waypoints as :func:`reference_at`'s arrays
        self.times_s = np.array([w.t_s for w in waypoints], dtype=np.float64)
        self.pos_m = np.array([w.pos_m for w in waypoints], dtype=np.float64).reshape(-1, 3)
        self.yaw_rad = np.array([w.yaw_rad for w in waypoints], dtype=np.float64)
        self._segment = 0

    @property
    def end_s(self) -> float:
        return float(self.times_s[-1])

    def at(self, t_s: float) -> Reference:
        x, y, z, vx, vy, vz, yaw, self._segment = reference_at(
            t_s, self.times_s, self.pos_m, self.yaw_rad, self._segment)
        return Reference((x, y, z), (vx, vy, vz), yaw)
