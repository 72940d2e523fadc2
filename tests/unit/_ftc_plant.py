"""A small quadrotor plant + controller for the observer tests (no sitl import: it is built
separately). Eq. 1 in NWU/FLU with the motors' first-order lag on ω², linear drag, gyroscopic
term, thrust/torque channel faults and per-rotor ω² offsets; a PD/PID cascade holds a target.
Plain floats, RK4. Not a reference simulator: just an exact model for the observers.
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable, Iterator
from dataclasses import dataclass

from companion.model.mixer import Mixer
from companion.model.vehicle import VehicleProfile
from companion.samples import Sample

FaultFn = Callable[[float], tuple[tuple[float, float, float, float], tuple[float, ...]]]


def no_fault(t: float) -> tuple[tuple[float, float, float, float], tuple[float, ...]]:
    return (0.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0)


@dataclass
class PlantRun:
    t_start_s: float = 70.0
    t_end_s: float = 125.0
    physics_hz: int = 250
    control_hz: int = 250
    sample_hz: int = 125
    z_noise_power: float = 0.0  # band-limited white noise power P on altitude: std sqrt(P·rate)
    #: White thrust disturbance of power P (two-sided PSD, N² s), held over
    #: ``actuator_noise_sample_s`` (std sqrt(P/T_s)): the paper's §5.1.3 actuator disturbance.
    actuator_noise_power: float = 0.0
    actuator_noise_sample_s: float = 0.01
    seed: int = 1
    circle_radius_m: float = 0.0  # > 0: fly a slow circle to excite attitude
    circle_period_s: float = 20.0


class Plant:
    def __init__(self, profile: VehicleProfile, fault: FaultFn = no_fault) -> None:
        self.p = profile
        self.mixer = Mixer(profile)
        self.fault = fault
        h = profile.hover_omega_sq_rad2_s2
        self.x = [0.0, 0.0, 10.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, h, h, h, h]
        self.w_cmd = (h, h, h, h)
        self.z_int = 0.0
        self.thrust_disturbance_n = 0.0  # not part of the true fault: what estimators see through
        self.spins = tuple(float(r.spin) for r in profile.rotors_by_number)

    def deriv(self, t: float, x: list[float]) -> list[float]:
        p = self.p
        fu, fr = self.fault(t)
        w_act = x[12:16]
        w_eff = [max(0.0, w_act[i] + fr[i]) for i in range(4)]
        u = self.mixer.forward(w_eff)
        ut, ux, uy, uz = u[0] + fu[0] + self.thrust_disturbance_n, u[1] + fu[1], u[2] + fu[2], u[3] + fu[3]
        phi, th, psi = x[6], x[7], x[8]
        pr, qr, rr = x[9], x[10], x[11]
        cf, sf, ct, st = math.cos(phi), math.sin(phi), math.cos(th), math.sin(th)
        cp, sp = math.cos(psi), math.sin(psi)
        b3 = (cf * st * cp + sf * sp, cf * st * sp - sf * cp, cf * ct)
        m, g = p.mass_kg, p.gravity_m_s2
        kv = p.linear_drag_n_s_m
        acc = [b3[i] * ut / m - kv[i] * x[3 + i] / m for i in range(3)]
        acc[2] -= g
        jx, jy, jz = p.inertia_kg_m2
        kw = p.angular_drag_n_m_s
        om = sum(s * math.sqrt(w) for s, w in zip(self.spins, w_eff, strict=True))
        hr = p.rotor_inertia_kg_m2 * om
        dp = (ux + (jy - jz) * qr * rr - qr * hr - kw[0] * pr) / jx
        dq = (uy + (jz - jx) * rr * pr + pr * hr - kw[1] * qr) / jy
        dr = (uz + (jx - jy) * pr * qr - kw[2] * rr) / jz
        tt = st / ct
        dphi = pr + sf * tt * qr + cf * tt * rr
        dth = cf * qr - sf * rr
        dpsi = (sf * qr + cf * rr) / ct
        tau = p.motor_time_constant_s
        dw = [(self.w_cmd[i] - w_act[i]) / tau for i in range(4)]
        return [x[3], x[4], x[5], acc[0], acc[1], acc[2], dphi, dth, dpsi, dp, dq, dr] + dw

    def rk4(self, t: float, h: float) -> None:
        x = self.x
        k1 = self.deriv(t, x)
        k2 = self.deriv(t + h / 2, [a + h / 2 * b for a, b in zip(x, k1, strict=True)])
        k3 = self.deriv(t + h / 2, [a + h / 2 * b for a, b in zip(x, k2, strict=True)])
        k4 = self.deriv(t + h, [a + h * b for a, b in zip(x, k3, strict=True)])
        self.x = [a + h / 6 * (b + 2 * c + 2 * d + e)
                  for a, b, c, d, e in zip(x, k1, k2, k3, k4, strict=True)]

    def control(self, dt: float, target: tuple[float, float, float],
                vel_ff: tuple[float, float, float]) -> None:
        p = self.p
        x = self.x
        m, g = p.mass_kg, p.gravity_m_s2
        ex = [target[i] - x[i] for i in range(3)]
        ev = [vel_ff[i] - x[3 + i] for i in range(3)]
        self.z_int += ex[2] * dt
        ax = 2.0 * ex[0] + 2.5 * ev[0]
        ay = 2.0 * ex[1] + 2.5 * ev[1]
        az = 6.0 * ex[2] + 4.0 * ev[2] + 3.0 * self.z_int
        th_d = math.atan2(ax, g + az)
        phi_d = math.atan2(-ay * math.cos(th_d), g + az)
        thrust = m * (g + az) / (math.cos(x[6]) * math.cos(x[7]))
        wn, z = 20.0, 0.8
        jx, jy, jz = p.inertia_kg_m2
        tx = jx * (wn * wn * (phi_d - x[6]) - 2 * z * wn * x[9])
        ty = jy * (wn * wn * (th_d - x[7]) - 2 * z * wn * x[10])
        tz = jz * (25.0 * (0.0 - x[8]) - 10.0 * x[11])
        w = self.mixer.inverse_unclipped((thrust, tx, ty, tz))
        lo, hi = self.mixer.omega_sq_min, self.mixer.omega_sq_max
        self.w_cmd = tuple(min(hi, max(lo, v)) for v in w)

    def run(self, cfg: PlantRun) -> Iterator[tuple[Sample, tuple[float, float, float, float]]]:
        """Yield (sample, true generalized fault) at the sample rate."""
        rng = random.Random(cfg.seed)
        h = 1.0 / cfg.physics_hz
        n_ctrl = cfg.physics_hz // cfg.control_hz
        n_samp = cfg.physics_hz // cfg.sample_hz
        std = math.sqrt(cfg.z_noise_power * cfg.sample_hz)
        n = int(round((cfg.t_end_s - cfg.t_start_s) * cfg.physics_hz))
        t0_ms = int(round(cfg.t_start_s * 1000))
        n_noise = max(1, int(round(cfg.actuator_noise_sample_s * cfg.physics_hz)))
        d_std = math.sqrt(cfg.actuator_noise_power / cfg.actuator_noise_sample_s)
        d_rng = random.Random(cfg.seed + 1000)
        for k in range(n + 1):
            t = cfg.t_start_s + k * h
            if d_std > 0.0 and k % n_noise == 0:
                self.thrust_disturbance_n = d_rng.gauss(0.0, d_std)
            if k % n_ctrl == 0:
                if cfg.circle_radius_m > 0.0:
                    w = 2 * math.pi / cfg.circle_period_s
                    tc = t - cfg.t_start_s
                    # Radius eased in over 10 s so the start is not a saturating step.
                    ramp = min(1.0, tc / 10.0)
                    r = cfg.circle_radius_m * ramp * ramp * (3.0 - 2.0 * ramp)
                    tgt = (r * math.sin(w * tc), r * (1 - math.cos(w * tc)), 10.0)
                    vff = (r * w * math.cos(w * tc), r * w * math.sin(w * tc), 0.0)
                else:
                    tgt, vff = (0.0, 0.0, 10.0), (0.0, 0.0, 0.0)
                self.control(n_ctrl * h, tgt, vff)
            if k % n_samp == 0:
                x = self.x
                z = x[2] + (rng.gauss(0.0, std) if std > 0.0 else 0.0)
                fu, fr = self.fault(t)
                # True generalized fault at this motor state (ARCHITECTURE's definition).
                w_act = x[12:16]
                w_eff = [max(0.0, w_act[i] + fr[i]) for i in range(4)]
                a = self.mixer.forward(w_eff)
                b = self.mixer.forward(w_act)
                true_f = (a[0] - b[0] + fu[0], a[1] - b[1] + fu[1], a[2] - b[2] + fu[2], a[3] - b[3] + fu[3])
                s = Sample.from_outputs(t0_ms + k * 1000 // cfg.physics_hz, (x[0], x[1], z),
                                        (x[3], x[4], x[5]), (x[6], x[7], x[8]), (x[9], x[10], x[11]),
                                        self.w_cmd, self.mixer)
                yield s, true_f
            self.rk4(t, h)


def thrust_sine(amplitude_n: float, period_s: float, t_on_s: float = 75.0) -> FaultFn:
    def f(t: float) -> tuple[tuple[float, float, float, float], tuple[float, ...]]:
        v = amplitude_n * math.sin(2 * math.pi * t / period_s) if t >= t_on_s else 0.0
        return (v, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0)

    return f


def rotor_sine(rotor: int, amplitude: float, omega_rad_s: float, t_on_s: float = 75.0) -> FaultFn:
    def f(t: float) -> tuple[tuple[float, float, float, float], tuple[float, ...]]:
        v = amplitude * math.sin(omega_rad_s * t) if t >= t_on_s else 0.0
        off = [0.0, 0.0, 0.0, 0.0]
        off[rotor - 1] = v
        return (0.0, 0.0, 0.0, 0.0), tuple(off)

    return f
