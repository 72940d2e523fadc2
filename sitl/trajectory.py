"""Reference trajectories r(t): hover at a point, timed waypoints, the §5.2 rectangle.

Owns: :class:`TrajectoryConfig` (the scenario's ``[trajectory]`` table) and
:class:`Trajectory`, a piecewise-linear path in time with its velocity as feedforward.
Must not touch: the controller, the simulator, I/O. Frame: model NWU, metres, seconds.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass
from typing import Literal

from companion.model.config import require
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


class Trajectory:
    """Piecewise-linear in time; before the first point it holds the first, after the last the last."""

    def __init__(self, waypoints: list[Waypoint]) -> None:
        if not waypoints:
            raise ValueError("a trajectory needs at least one waypoint")
        self.waypoints = waypoints
        self._t = [w.t_s for w in waypoints]

    @property
    def end_s(self) -> float:
        return self._t[-1]

    def at(self, t_s: float) -> Reference:
        wps = self.waypoints
        if t_s <= self._t[0] or len(wps) == 1:
            w = wps[0]
            return Reference(w.pos_m, (0.0, 0.0, 0.0), w.yaw_rad)
        if t_s >= self._t[-1]:
            w = wps[-1]
            return Reference(w.pos_m, (0.0, 0.0, 0.0), w.yaw_rad)
        k = bisect.bisect_right(self._t, t_s) - 1
        a, b = wps[k], wps[k + 1]
        span = b.t_s - a.t_s
        s = (t_s - a.t_s) / span
        pa, pb = a.pos_m, b.pos_m
        pos = (pa[0] + s * (pb[0] - pa[0]), pa[1] + s * (pb[1] - pa[1]), pa[2] + s * (pb[2] - pa[2]))
        vel = ((pb[0] - pa[0]) / span, (pb[1] - pa[1]) / span, (pb[2] - pa[2]) / span)
        return Reference(pos, vel, a.yaw_rad + s * (b.yaw_rad - a.yaw_rad))
