"""The simulated vehicle and its autopilot core, one physics tick at a time.

Owns: :class:`Simulator` — integer ticks, the control schedule, motor lag, engine_mul, fault
application (with the healthy shadow motor state that makes :meth:`Simulator.truth` exact),
actuator disturbance, sensor noise, ground contact and events. This is the seam the MAVLink
endpoint wraps (docs/ARCHITECTURE.md "sitl.sim.Simulator").
Must not touch: sockets, wall clocks, files, MAVLink. Pacing is the caller's business.

One tick: (1) on control ticks, sample the measurement and run the controller and the mixer;
(2) advance each motor's speed toward its command by the exact first-order lag; (3) apply
faults to the healthy ω² (faults act after the motor, so the motor state itself stays
healthy); (4) integrate eq. 1 over dt with that input held; (5) ground contact.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from companion.model.frames import wrap_pi
from companion.model.jit import jit, prune_stale_caches
from companion.model.mixer import allocate_into
from sitl.control import N_GAINS, CascadeController, Compensation, ControlConfig, Reference, cascade_law
from sitl.faults import Fault, FaultSet, apply_faults
from sitl.noise import BandLimitedNoise, NoiseConfig, next_sample_s
from sitl.physics import C_ALPHA, PhysicsParams, load_kernels, motor_lag, motor_lag_factor, plant_tick
from sitl.rotor_loss import RotorLossController
from sitl.scenario import Scenario
from sitl.trajectory import Trajectory, reference_at

Vec3 = tuple[float, float, float]
Vec4 = tuple[float, float, float, float]


_ZERO4: Vec4 = (0.0, 0.0, 0.0, 0.0)
#: a healthy rotor at or below this ω² [rad²/s²] is stopped: its effectiveness is reported as 1
_STOPPED_OMEGA_SQ = 1e-9


class SimError(ValueError):
    """A request the simulator cannot honour (bad rotor number, unknown controller)."""


class EventKind(StrEnum):
    TOUCHDOWN = "touchdown"
    LIFTOFF = "liftoff"
    CRASH = "crash"
    FAULT_START = "fault_start"
    FAULT_END = "fault_end"
    ARMED = "armed"
    DISARMED = "disarmed"


@dataclass(frozen=True)
class SimEvent:
    tick: int
    time_s: float
    kind: EventKind
    detail: str = ""


@dataclass(frozen=True)
class Target:
    """Position setpoint (NWU). A non-zero ``vel_m_s`` moves the setpoint at that velocity from
    the moment it is set (velocity feedforward; a descending target is a landing); it stops
    ``control.ground_ref_floor_m`` below the ground."""

    pos_m: Vec3
    vel_m_s: Vec3 = (0.0, 0.0, 0.0)
    yaw_rad: float = 0.0


@dataclass(frozen=True)
class VehicleState:
    """True state in the model frame."""

    pos_m: Vec3
    vel_m_s: Vec3
    euler_rad: Vec3
    rates_rad_s: Vec3
    rotor_omega_rad_s: tuple[float, ...]


@dataclass(frozen=True)
class Measurement:
    """Measured outputs (true state plus sensor noise), sampled on the last control tick."""

    time_s: float
    pos_m: Vec3
    vel_m_s: Vec3
    euler_rad: Vec3
    rates_rad_s: Vec3


@dataclass(frozen=True)
class FaultTruth:
    """What acts on the body minus what healthy rotors would give at the same motor state."""

    u_offset: Vec4
    rotor_omega_sq_offset: tuple[float, ...]
    rotor_effectiveness: tuple[float, ...]


class Simulator:
    def __init__(self, scenario: Scenario, rng: np.random.Generator | None = None) -> None:
        sc = scenario
        self.scenario = sc
        prof = sc.vehicle
        self.profile = prof
        self.params = PhysicsParams.from_profile(prof)
        self.n_rotors = prof.n_rotors
        self.dt_s = sc.rates.dt_s
        self._physics_hz = sc.rates.physics_hz
        self._control_every = sc.rates.physics_hz // sc.rates.control_hz
        if sc.rates.integrator not in ("rk4", "rk2"):
            raise SimError(f"unknown integrator {sc.rates.integrator!r} (rk4, rk2)")
        self._rk4 = sc.rates.integrator == "rk4"
        self._alpha = motor_lag_factor(self.dt_s, prof.motor_time_constant_s)
        # the compiled plant step's inputs (sitl.physics.plant_tick): constants, eq. 5 + spins
        self._pc = self.params.kernel_constants(self.dt_s, self._alpha)
        self._cols = self.params.kernel_columns()
        _load_kernels()  # here, not inside the first tick (a paced endpoint would miss deadlines)
        self._weight_n = prof.weight_n
        self.tick = 0
        rng = rng if rng is not None else np.random.default_rng(sc.seed)
        # Separate streams so adding actuator noise does not change the sensor noise sequence.
        self._sensor_rng, self._act_rng = rng.spawn(2)
        self._sensor: BandLimitedNoise | None = None
        self._act: BandLimitedNoise | None = None
        self._build_noise(sc.noise)

        ini = sc.initial
        # State and rotor speeds live in float64 arrays that the compiled step updates in place;
        # Python reads them with .tolist() (plain floats) where it needs them.
        self._s = np.array([*ini.pos_m, *ini.vel_m_s, *ini.euler_rad, *ini.rates_rad_s], dtype=np.float64)
        self.on_ground = ini.pos_m[2] <= 0.0
        if self.on_ground:
            self._rest_on_ground()
        self.crashed = False
        self.armed = ini.armed
        hover_w2 = prof.hover_omega_sq_rad2_s2
        spin = ini.hover_rotors and ini.armed
        self._omega = np.full(self.n_rotors, math.sqrt(hover_w2) if spin else 0.0)
        self.rotor_cmd_omega_sq: tuple[float, ...] = (hover_w2 if spin else 0.0,) * self.n_rotors
        self.u_cmd: Vec4 = (prof.weight_n if spin else 0.0, 0.0, 0.0, 0.0)
        self.saturated = False
        self.disturbance_u: Vec4 = (0.0, 0.0, 0.0, 0.0)

        self.controller = CascadeController(prof, sc.control, 1.0 / sc.rates.control_hz)
        self._ground_floor_m = sc.control.ground_ref_floor_m
        self._pftc = sc.controller == "pftc"
        self._comp = sc.compensation
        self._mixer = prof.mixer(sc.compensation.effectiveness)
        self._forward = prof.mixer()
        self.engine_mul: list[float] = list(sc.engine_mul) if sc.engine_mul else [1.0] * self.n_rotors
        self._faults = FaultSet(sc.faults, prof.thrust_coeff_n_s2, self._forward.matrix)

        self._target = Target(ini.pos_m, (0.0, 0.0, 0.0), ini.euler_rad[2])
        self._target_t0_s = 0.0
        self._traj: Trajectory | None = sc.trajectory.build()
        self._traj_t0_s = 0.0
        self.reference = self._reference(0.0)
        self._y: tuple[float, ...] = tuple(self._s.tolist())
        self._y_time_s = 0.0
        self._omega_target = self._omega.copy()
        # Shadow motors driven by the unscaled command, only while engine_mul is active: the
        # "healthy" reference of truth() (engine_mul is a fault, so it must show in the truth).
        self._omega_h: np.ndarray | None = None
        self._omega_h_target: np.ndarray | None = None
        self._faulted = False  # a fault acted in the last tick: effective ω² in _w2_buf, offsets in _chan_buf
        self._w2_buf = np.zeros(self.n_rotors)  # the effective ω² handed to the compiled step
        self._healthy_truth = FaultTruth(_ZERO4, (0.0,) * self.n_rotors, (1.0,) * self.n_rotors)
        self._truth_memo: tuple[int, FaultTruth] = (-1, self._healthy_truth)
        self._chan_buf = np.zeros(4)
        self._prod_buf = np.zeros(4)
        self._events: list[SimEvent] = []
        # while set, the rotor-loss law flies instead of the cascade and the mixer
        self._rotor_loss: RotorLossController | None = None

    # -- clock ------------------------------------------------------------------------------
    @property
    def time_s(self) -> float:
        return self.tick / self._physics_hz

    @property
    def time_boot_ms(self) -> int:
        return self.tick * 1000 // self._physics_hz

    @property
    def time_usec(self) -> int:
        return self.tick * 1_000_000 // self._physics_hz

    # -- commands ---------------------------------------------------------------------------
    def arm(self) -> None:
        if not self.armed:
            self.armed = True
            self.controller.reset()
            self._event(EventKind.ARMED)

    def disarm(self) -> None:
        if self.armed:
            self.armed = False
            self.controller.reset()
            self._rotor_loss = None
            self.rotor_cmd_omega_sq = (0.0,) * self.n_rotors
            self.u_cmd = (0.0, 0.0, 0.0, 0.0)
            self._update_motor_targets()
            self._event(EventKind.DISARMED)

    def set_target(self, target: Target) -> None:
        """Position setpoint; a trajectory, while set, overrides it."""
        self._target = target
        self._target_t0_s = self.time_s

    def set_trajectory(self, traj: Trajectory | None) -> None:
        """Follow ``traj`` with its time 0 at now; ``None`` returns to the target."""
        self._traj = traj
        self._traj_t0_s = self.time_s

    def start_rotor_loss(self, lost_rotor: int, descent_speed_m_s: float | None = None) -> None:
        """Fly on the other rotors with the relaxed-hover law (sitl.rotor_loss) from the next
        control tick until disarmed: hold the present horizontal position, descend, motors off at
        touchdown. Raises :class:`sitl.rotor_loss.RotorLossError` if the vehicle has no such
        equilibrium."""
        if not 1 <= lost_rotor <= self.n_rotors:
            raise SimError(f"rotor {lost_rotor} does not exist (1..{self.n_rotors})")
        s = self._s
        self._rotor_loss = RotorLossController(self.profile, lost_rotor, self._control_every * self.dt_s,
                                               (float(s[0]), float(s[1])), self.scenario.rotor_loss,
                                               descent_speed_m_s)

    @property
    def rotor_loss(self) -> RotorLossController | None:
        """The rotor-loss law while it flies (None: the cascade flies)."""
        return self._rotor_loss

    def set_controller(self, name: str) -> None:
        if name not in ("normal", "pftc"):
            raise SimError(f"unknown controller {name!r} (normal, pftc)")
        self._pftc = name == "pftc"

    @property
    def controller_name(self) -> str:
        return "pftc" if self._pftc else "normal"

    def set_control_config(self, cfg: ControlConfig) -> None:
        """New gains and limits for the cascade; the altitude integrator carries over (no bump)."""
        old = self.controller
        new = CascadeController(self.profile, cfg, old.dt_s)
        new.integral_m_s = old.integral_m_s
        self.controller = new
        self.scenario = self.scenario.replace(control=cfg)

    def set_noise(self, noise: NoiseConfig) -> None:
        """New noise powers from now on; the random streams continue (same seed, same run)."""
        self._build_noise(noise)
        self.scenario = self.scenario.replace(noise=noise)

    def _build_noise(self, nz: NoiseConfig) -> None:
        self._sensor = (BandLimitedNoise(self._sensor_rng, nz.sensor_power, nz.sample_time_s)
                        if nz.has_sensor_noise else None)
        self._act = (BandLimitedNoise(self._act_rng, nz.actuator_power, nz.sample_time_s)
                     if nz.has_actuator_noise else None)
        if self._act is None:
            self.disturbance_u = (0.0, 0.0, 0.0, 0.0)

    def set_compensation(self, comp: Compensation) -> None:
        eff = comp.effectiveness
        if eff is not None and len(eff) != self.n_rotors:
            raise SimError(f"effectiveness needs {self.n_rotors} entries, got {len(eff)}")
        self._comp = comp
        self._mixer = self.profile.mixer(eff)

    @property
    def compensation(self) -> Compensation:
        return self._comp

    def add_fault(self, fault: Fault) -> None:
        if fault.target == "rotor" and not 1 <= fault.rotor <= self.n_rotors:
            raise SimError(f"rotor {fault.rotor} does not exist (1..{self.n_rotors})")
        self._faults.add(fault)

    def clear_faults(self, rotor: int | None = None) -> None:
        """Remove all faults (``None``) or those on one rotor."""
        self._faults.remove(lambda f: rotor is None or (f.target == "rotor" and f.rotor == rotor))

    @property
    def faults(self) -> tuple[Fault, ...]:
        return tuple(self._faults.faults)

    # -- observation ------------------------------------------------------------------------
    @property
    def state(self) -> VehicleState:
        s = self._s.tolist()
        return VehicleState((s[0], s[1], s[2]), (s[3], s[4], s[5]), (s[6], s[7], wrap_pi(s[8])),
                            (s[9], s[10], s[11]), tuple(self._omega.tolist()))

    @property
    def state_vector(self) -> tuple[float, ...]:
        """The 12-float true state, order x y z vx vy vz phi theta psi p q r."""
        return tuple(self._s.tolist())

    def measurement(self) -> Measurement:
        y = self._y
        return Measurement(self._y_time_s, (y[0], y[1], y[2]), (y[3], y[4], y[5]),
                           (y[6], y[7], wrap_pi(y[8])), (y[9], y[10], y[11]))

    @property
    def measurement_vector(self) -> tuple[float, ...]:
        return self._y

    @property
    def rotor_pwm_us(self) -> tuple[float, ...]:
        f = self.profile.omega_sq_to_pwm
        return tuple(f(w) for w in self.rotor_cmd_omega_sq)

    @property
    def rotor_omega_sq_healthy(self) -> tuple[float, ...]:
        """ω² that healthy rotors would have at the commanded outputs (no engine_mul, no fault)."""
        om = (self._omega if self._omega_h is None else self._omega_h).tolist()
        return tuple(w * w for w in om)

    @property
    def rotor_omega_sq_effective(self) -> tuple[float, ...]:
        """ω² that acts on the body (after engine_mul and faults)."""
        if self._faulted:
            return tuple(self._w2_buf.tolist())
        return tuple(w * w for w in self._omega.tolist())

    @property
    def rotor_omega_rad_s(self) -> tuple[float, ...]:
        """Each rotor's speed [rad/s] (the motor state, before any fault)."""
        return tuple(self._omega.tolist())

    def truth(self) -> FaultTruth:
        if not self._faulted and self._omega_h is None:
            # No fault and no engine_mul: effective = healthy, and the general formula below gives
            # exactly zeros and ones (x - x == 0.0); recorded at 100 Hz, it costs ~15 µs.
            return self._healthy_truth
        if self._truth_memo[0] == self.tick:
            # the truth only changes in step(): the endpoint's FTC_SIM_TRUTH and the zenoh truth
            # publisher both ask for it on the same frame
            return self._truth_memo[1]
        h = self.rotor_omega_sq_healthy
        e = self.rotor_omega_sq_effective
        fe = self._forward.forward(e)
        fh = self._forward.forward(h)
        c = self._chan_buf.tolist() if self._faulted else _ZERO4
        u = (fe[0] + c[0] - fh[0], fe[1] + c[1] - fh[1], fe[2] + c[2] - fh[2], fe[3] + c[3] - fh[3])
        eff = tuple(ei / hi if hi > _STOPPED_OMEGA_SQ else 1.0 for ei, hi in zip(e, h, strict=True))
        truth = FaultTruth(u, tuple(ei - hi for ei, hi in zip(e, h, strict=True)), eff)
        self._truth_memo = (self.tick, truth)
        return truth

    def pop_events(self) -> list[SimEvent]:
        ev = self._events
        self._events = []
        return ev

    # -- the tick ---------------------------------------------------------------------------
    def step(self) -> None:
        """Exactly one physics tick."""
        tick = self.tick
        t = tick / self._physics_hz
        if tick % self._control_every == 0:
            self._control(t)
            self._update_motor_targets()
        om = self._omega
        faults = self._faults
        faulted = bool(faults.faults) and faults.any_active(t)
        self._faulted = faulted
        ht = self._omega_h_target
        if ht is not None:
            # shadow motors (engine_mul): they start where the real motors are, before this lag
            oh = self._omega_h if self._omega_h is not None else om.copy()
            motor_lag(oh, ht, self._alpha)
            self._omega_h = oh
        else:
            self._omega_h = None
        if faults.faults:
            for kind, k in faults.edges(t - self.dt_s, t):
                self._event(EventKind(kind), f"fault {k}: {faults.describe(k)}")
        if self.crashed:
            # (2) the motors still follow their commands; (3) the faults still act (truth)
            motor_lag(om, self._omega_target, self._alpha)
            if faulted:
                self._w2_buf[:] = (om * om).tolist()
                faults.apply_into(t, self._w2_buf, self._chan_buf)
            self.tick = tick + 1
            return
        e0 = e1 = e2 = e3 = 0.0
        if self._act is not None:
            d = self._act.at(t)
            self.disturbance_u = (d[0], d[1], d[2], d[3])
            e0, e1, e2, e3 = d[0], d[1], d[2], d[3]
        # (2) motor lag, (3) faults after the motors (on ω²; the motor state stays healthy),
        # (4) eq. 1 and the ground test: compiled (sitl.physics.plant_tick, sitl.faults)
        on_ground = self.on_ground
        weight = self._weight_n
        min_thrust = weight if on_ground else -math.inf
        if faulted:
            u_t = _faulted_plant_tick(self._s, om, self._omega_target, self._w2_buf, self._cols, self._pc,
                                      faults.table, len(faults.faults), t, faults.thrust_coeff_n_s2,
                                      self._chan_buf, self._prod_buf, e0, e1, e2, e3, min_thrust, self._rk4)
        else:
            u_t = plant_tick(self._s, om, self._omega_target, self._w2_buf, self._cols, self._pc, True,
                             False, e0, e1, e2, e3, min_thrust, self._rk4)
        if on_ground:
            if u_t > weight:
                self.on_ground = False
                self._event(EventKind.LIFTOFF, f"thrust {u_t:.2f} N")
            else:
                self.tick = tick + 1
                return
        if self._s[2] <= 0.0:
            self._touchdown()
        self.tick = tick + 1

    # -- internals --------------------------------------------------------------------------
    def _control(self, t: float) -> None:
        s = self._s.tolist()
        if self._sensor is not None:
            n = self._sensor.at(t)
            self._y = tuple(a + b for a, b in zip(s, n, strict=True))
        else:
            self._y = tuple(s)
        self._y_time_s = t
        ref = self._reference(t)
        self.reference = ref
        if not self.armed:
            self.rotor_cmd_omega_sq = (0.0,) * self.n_rotors
            self.u_cmd = (0.0, 0.0, 0.0, 0.0)
            return
        rl = self._rotor_loss
        if rl is not None:
            # controller selection: the rotor-loss law replaces the cascade, the compensation and
            # the mixer; it turns the motors off at touchdown and the vehicle disarms
            self.rotor_cmd_omega_sq, self.u_cmd = rl.update(self._y, self.on_ground)
            self.saturated = False
            if rl.landed:
                self.disarm()
            return
        integrate = not self.on_ground and not self.saturated
        un = self.controller.update(self._y, ref, integrate, self._pftc)
        o = self._comp.u_offset
        u = (un[0] + o[0], un[1] + o[1], un[2] + o[2], un[3] + o[3])
        self.u_cmd = u
        mix = self._mixer.allocate(u)
        self.saturated = mix.saturated
        self.rotor_cmd_omega_sq = mix.omega_sq_cmd

    def _reference(self, t: float) -> Reference:
        if self._traj is not None:
            return self._traj.at(t - self._traj_t0_s)
        tg = self._target
        v = tg.vel_m_s
        if v == (0.0, 0.0, 0.0):
            return Reference(tg.pos_m, v, tg.yaw_rad)
        dt = t - self._target_t0_s
        p = tg.pos_m
        z = p[2] + v[2] * dt
        vz = v[2]
        if z < self._ground_floor_m and vz < 0.0:
            z, vz = self._ground_floor_m, 0.0
        return Reference((p[0] + v[0] * dt, p[1] + v[1] * dt, z), (v[0], v[1], vz), tg.yaw_rad)

    def _update_motor_targets(self) -> None:
        """Rotor speed each ESC drives toward: the command (through engine_mul), as ω."""
        cmd = self.rotor_cmd_omega_sq
        mul = self.engine_mul
        if mul.count(1.0) != len(mul):
            self._omega_h_target = np.array([math.sqrt(c) if c > 0.0 else 0.0 for c in cmd])
            cmd = tuple(c if k == 1.0 else self._engine_scaled(c, k) for c, k in zip(cmd, mul, strict=True))
        else:
            self._omega_h_target = None
        self._omega_target[:] = [math.sqrt(c) if c > 0.0 else 0.0 for c in cmd]

    def _engine_scaled(self, omega_sq: float, mul: float) -> float:
        """ArduPilot SIM_ENGINE_MUL: pwm' = (pwm - pwm_min)·mul + pwm_min, before the motor lag."""
        prof = self.profile
        pmin = prof.pwm.min_us
        return prof.pwm_to_omega_sq((prof.omega_sq_to_pwm(omega_sq) - pmin) * mul + pmin)

    def _touchdown(self) -> None:
        s = self._s
        speed = -float(s[5])
        tilt = math.acos(max(-1.0, min(1.0, math.cos(s[6]) * math.cos(s[7]))))
        ct = self.scenario.contact
        self._event(EventKind.TOUCHDOWN, f"vertical speed {speed:.3f} m/s, tilt {math.degrees(tilt):.1f} deg")
        if speed > ct.crash_speed_m_s or tilt > ct.crash_tilt_rad:
            self.crashed = True
            self._event(EventKind.CRASH, f"touchdown at {speed:.2f} m/s, tilt {math.degrees(tilt):.1f} deg")
        self.on_ground = True
        self.controller.reset()
        if self._rotor_loss is not None:
            self.disarm()  # the rotor-loss landing ends at touchdown: motors off at once, no hop
        s[2] = 0.0
        for k in (3, 4, 5, 9, 10, 11):
            s[k] = 0.0
        if not self.crashed:
            s[6] = s[7] = 0.0  # the legs level it

    def _rest_on_ground(self) -> None:
        s = self._s
        s[2] = 0.0
        for k in (3, 4, 5, 6, 7, 9, 10, 11):
            s[k] = 0.0

    def _event(self, kind: EventKind, detail: str = "") -> None:
        self._events.append(SimEvent(self.tick, self.tick / self._physics_hz, kind, detail))


@jit()
def _faulted_plant_tick(s: np.ndarray, om: np.ndarray, om_target: np.ndarray, w2: np.ndarray,
                        cols: np.ndarray, pc: np.ndarray, ft: np.ndarray, nf: int, t: float, b: float,
                        chan: np.ndarray, prod: np.ndarray, d0: float, d1: float, d2: float, d3: float,
                        min_thrust_n: float, rk4: bool) -> float:
    """:func:`sitl.physics.plant_tick` with the faults of table ``ft`` acting after the motor
    lag: lag, ω² = ω·ω, :func:`sitl.faults.apply_faults` (effective ω² into ``w2``, channel
    offsets into ``chan``), then the plant with those and the disturbance (d0..d3) added."""
    motor_lag(om, om_target, pc[C_ALPHA])
    for i in range(om.shape[0]):
        w2[i] = om[i] * om[i]
    apply_faults(ft, nf, t, w2, b, cols, chan, prod)
    return plant_tick(s, om, om_target, w2, cols, pc, False, True, chan[0] + d0, chan[1] + d1,
                      chan[2] + d2, chan[3] + d3, min_thrust_n, rk4)


_sim_kernels_ready = False


def _load_kernels() -> None:
    global _sim_kernels_ready
    if _sim_kernels_ready:
        return
    load_kernels()
    from sitl.faults import NF
    from sitl.physics import N_CONST

    n = 4
    om = np.ones(n)
    ft = np.zeros((1, NF))
    ft[0, -1] = np.nan
    _faulted_plant_tick(np.zeros(12), om, om.copy(), om.copy(), np.zeros((5, n)), np.ones(N_CONST), ft, 1,
                        0.0, 1.0, np.zeros(4), np.zeros(4), 0.0, 0.0, 0.0, 0.0, -math.inf, True)
    apply_faults(ft, 1, 0.0, om, 1.0, np.zeros((5, n)), np.zeros(4), np.zeros(4))
    # the laws of the control tick, with the argument types the tick passes
    cascade_law(np.ones(N_GAINS), (0.0,) * 12, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, True, 1.0, 1.0, 1.0,
                1.0)
    reference_at(0.0, np.zeros(1), np.zeros((1, 3)), np.zeros(1), 0)
    allocate_into(1.0, 0.0, 0.0, 0.0, np.ones((n, 4)), np.ones(n), 0.0, 0.5, om, np.zeros((4, n)))
    next_sample_s(0.0, 1.0)
    _sim_kernels_ready = True


def compile_kernels() -> float:
    """Compile the tick's kernels (or load them from numba's disk cache) if this process has not
    yet; returns the seconds it took (~5 s compiling, ~0.5 s loading, 0 once loaded)."""
    import time

    t0 = time.monotonic()
    prune_stale_caches()
    _load_kernels()
    return time.monotonic() - t0


__all__ = [
    "EventKind", "FaultTruth", "Measurement", "SimError", "SimEvent", "Simulator", "Target",
    "VehicleState", "compile_kernels",
]
