"""mavftc's simulated autopilot: quadrotor physics, its own controllers, faults, offline runs.

Owns nothing itself; see the modules (physics, control, faults, noise, trajectory, scenario,
sim, trace, offline, plots). Must not be imported by ``companion``.
"""
