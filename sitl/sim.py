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

import copy
import math
from dataclasses import dataclass
from enum import StrEnum
from typing import Any, Generic, Protocol, TypeVar

import numpy as np

from companion.model.frames import wrap_pi
from companion.model.jit import JIT_ACTIVE, fast_callable, prune_stale_caches
from companion.model.mixer import Mixer, allocate_into
from sitl import sim_kernel as K
from sitl.control import N_GAINS, CascadeController, Compensation, ControlConfig, Reference, cascade_law
from sitl.faults import Fault, FaultSet, apply_faults
from sitl.noise import BandLimitedNoise, NoiseConfig, next_sample_s
from sitl.physics import PhysicsParams, load_kernels, motor_lag, motor_lag_factor, plant_tick
from sitl.rotor_loss import RotorLossController
from sitl.scenario import Scenario
from sitl.sim_kernel import faulted_plant_tick
from sitl.trajectory import Trajectory, reference_at

Vec3 = tuple[float, float, float]
Vec4 = tuple[float, float, float, float]


_ZERO4: Vec4 = (0.0, 0.0, 0.0, 0.0)
#: a Simulator attribute's type (:class:`_Synced`)
T = TypeVar("T")
#: a healthy rotor at or below this ω² [rad²/s²] is stopped: its effectiveness is reported as 1
_STOPPED_OMEGA_SQ = K._STOPPED_OMEGA_SQ
#: the controllers the compiled ticks run (sitl.sim_kernel); any other runs tick by tick
_KERNEL_CONTROLLERS = ("normal", "pftc")
#: event rows the compiled ticks may fill before they return, beyond one tick's worth
_EVENT_ROWS = 64
#: what every compiled call reads and writes of the integer vector, and its usual answer
_K_TICK, _K_GND, _K_CRASH, _K_ARMED, _K_FAULTED = K.K_TICK, K.K_GND, K.K_CRASH, K.K_ARMED, K.K_FAULTED
_X_DONE = K.X_DONE


class RowRecorder(Protocol):
    """Where :meth:`Simulator.advance` puts trace rows (:class:`sitl.trace.TraceRecorder`)."""

    def record(self, sim: Simulator) -> None: ...

    def add_rows(self, rows: np.ndarray, n_rotors: int) -> None: ...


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


class _CompiledTicks:
    """The compiled ticks' vectors (sitl.sim_kernel K_*/V_*: ``kv`` also holds the Simulator's
    state arrays, as views, :func:`sitl.sim_kernel.state_views`), configuration and scratch."""

    __slots__ = ("ki", "kim", "kv", "cfg", "cmd_arr", "mix_work", "mix_arrays", "ev_rows", "ev_tick",
                 "row_width", "packed", "no_rows")

    def __init__(self, n_rotors: int) -> None:
        self.ki = np.zeros(K.N_KI, dtype=np.int64)
        #: ki's items as Python ints, read and written at every compiled call (numpy's own item
        #: access costs several times more, from cold caches)
        self.kim = self.ki.data
        self.kv = np.zeros(K.state_offsets(self.ki, n_rotors))
        #: the configuration the last pack put together (sitl.sim_kernel.config_buffer)
        self.cfg = _NO_BLOCK
        #: the command and the mixer's scratch: views of kv, bound with the Simulator's (_bind_state)
        self.cmd_arr = self.mix_work = _NO_BLOCK
        self.mix_arrays: tuple[Mixer, np.ndarray, np.ndarray] | None = None
        self.ev_rows = np.zeros((0, K.EVENT_FIELDS))
        #: the head of ev_rows with room for one tick's events (advance's stop_on_event)
        self.ev_tick = self.ev_rows
        self.row_width = K.row_width(n_rotors)
        #: what the vectors were packed from (Simulator._packed_key)
        self.packed: tuple[object, ...] = ()
        self.no_rows = np.zeros((0, self.row_width))

    def __deepcopy__(self, memo: dict[int, Any]) -> _CompiledTicks:
        # a memoryview does not copy: the copy's is made of its own ki
        twin = object.__new__(_CompiledTicks)
        memo[id(self)] = twin
        for name in self.__slots__:
            if name != "kim":
                setattr(twin, name, copy.deepcopy(getattr(self, name), memo))
        twin.kim = twin.ki.data
        return twin


def _liftoff_detail(thrust_n: float) -> str:
    return f"thrust {thrust_n:.2f} N"


def _touchdown_detail(speed_m_s: float, tilt_rad: float) -> str:
    return f"vertical speed {speed_m_s:.3f} m/s, tilt {math.degrees(tilt_rad):.1f} deg"


def _crash_detail(speed_m_s: float, tilt_rad: float) -> str:
    return f"touchdown at {speed_m_s:.2f} m/s, tilt {math.degrees(tilt_rad):.1f} deg"


class _Synced(Generic[T]):
    """A Simulator attribute the compiled ticks may hold newer in their vectors: read after the
    Simulator has unpacked them (``Simulator._sync``), and written after it, so that a write is
    not undone by the next unpack. ``private`` is the attribute the value lives in."""

    def __init__(self, private: str, doc: str) -> None:
        self.private = private
        self.__doc__ = doc

    def __get__(self, sim: Any, owner: type | None = None) -> T:
        if sim is None:  # looked up on the class (a stand-in borrowing it)
            return self  # type: ignore[return-value]
        if sim._in_vectors:
            sim._sync()
        return getattr(sim, self.private)  # type: ignore[no-any-return]

    def __set__(self, sim: Any, value: T) -> None:
        sim._sync()
        setattr(sim, self.private, value)

class Simulator:
    """One vehicle: :meth:`step` advances one tick in Python (the reference), :meth:`advance`
    many ticks, in one compiled call (:mod:`sitl.sim_kernel`) where :meth:`_kernel_supported`
    says so and tick by tick otherwise; the results are the same to the bit."""

    #: advance() runs the compiled ticks where :meth:`_kernel_supported` (numba active by
    #: default; an instance or a test may set it either way, interpreted the kernel is slow)
    use_kernel: bool = JIT_ACTIVE

    def __init__(self, scenario: Scenario, rng: np.random.Generator | None = None, *,
                 per_tick_kernels: bool = True) -> None:
        """``per_tick_kernels=False``: leave the kernels of :meth:`step` to load at its first call
        (~0.1 s; a caller that only calls :meth:`advance` on a supported configuration never
        needs them)."""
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
        # here, not inside the first tick (a paced endpoint would miss deadlines)
        _load_kernels(per_tick=per_tick_kernels, compiled_ticks=JIT_ACTIVE)
        self._weight_n = prof.weight_n
        self.tick = 0
        rng = rng if rng is not None else np.random.default_rng(sc.seed)
        # Separate streams so adding actuator noise does not change the sensor noise sequence.
        self._sensor_rng, self._act_rng = rng.spawn(2)
        self._sensor: BandLimitedNoise | None = None
        self._act: BandLimitedNoise | None = None
        self._build_noise(sc.noise)

        ini = sc.initial
        # what advance() hands the compiled ticks, in one attribute: step() reads this object's
        # attributes at every tick, and each one more makes its dict lookups a little slower
        self._kc = _CompiledTicks(self.n_rotors)
        # State and rotor speeds live in float64 arrays that the compiled step updates in place
        # (views of the compiled ticks' vector); Python reads them with .tolist() (plain floats)
        # where it needs them.
        self._bind_state()
        self._s[:] = (*ini.pos_m, *ini.vel_m_s, *ini.euler_rad, *ini.rates_rad_s)
        self.on_ground = ini.pos_m[2] <= 0.0
        if self.on_ground:
            self._rest_on_ground()
        self.crashed = False
        self.armed = ini.armed
        hover_w2 = prof.hover_omega_sq_rad2_s2
        spin = ini.hover_rotors and ini.armed
        self._omega[:] = math.sqrt(hover_w2) if spin else 0.0
        self._rotor_cmd_omega_sq: tuple[float, ...] = (hover_w2 if spin else 0.0,) * self.n_rotors
        self._u_cmd: Vec4 = (prof.weight_n if spin else 0.0, 0.0, 0.0, 0.0)
        self._saturated = False
        self._disturbance_u: Vec4 = (0.0, 0.0, 0.0, 0.0)

        self._controller = CascadeController(prof, sc.control, 1.0 / sc.rates.control_hz)
        self._ground_floor_m = sc.control.ground_ref_floor_m
        self._pftc = sc.controller == "pftc"
        self._comp = sc.compensation
        self._mixer = prof.mixer(sc.compensation.effectiveness)
        self._forward = prof.mixer()
        self._engine_mul: list[float] = list(sc.engine_mul) if sc.engine_mul else [1.0] * self.n_rotors
        self._faults = FaultSet(sc.faults, prof.thrust_coeff_n_s2, self._forward.matrix)

        self._target = Target(ini.pos_m, (0.0, 0.0, 0.0), ini.euler_rad[2])
        self._target_t0_s = 0.0
        self._traj: Trajectory | None = sc.trajectory.build()
        self._traj_t0_s = 0.0
        self._ref = self._reference(0.0)
        self._y: tuple[float, ...] = tuple(self._s.tolist())
        self._y_time_s = 0.0
        self._omega_target[:] = self._omega
        # Shadow motors driven by the unscaled command, only while engine_mul is active: the
        # "healthy" reference of truth() (engine_mul is a fault, so it must show in the truth).
        self._omega_h: np.ndarray | None = None
        self._omega_h_target: np.ndarray | None = None
        self._faulted = False  # a fault acted in the last tick: effective ω² in _w2_buf, offsets in _chan_buf
        # _w2_buf: the effective ω² handed to the compiled step
        self._healthy_truth = FaultTruth(_ZERO4, (0.0,) * self.n_rotors, (1.0,) * self.n_rotors)
        self._truth_memo: tuple[int, FaultTruth] = (-1, self._healthy_truth)
        self._events: list[SimEvent] = []
        # while set, the rotor-loss law flies instead of the cascade and the mixer
        self._rotor_loss: RotorLossController | None = None
        #: the compiled ticks' vectors hold newer state than the Python attributes they are
        #: unpacked into (:meth:`_sync`): set by a compiled advance, cleared by the first look
        self._in_vectors = False

    def _bind_state(self) -> None:
        """The state arrays as views of the compiled ticks' vector (its values, whatever they are)."""
        kc = self._kc
        (self._s, self._omega, self._omega_target, self._w2_buf, self._chan_buf, self._prod_buf, kc.cmd_arr,
         kc.mix_work) = K.state_views(kc.ki, kc.kv)

    def __deepcopy__(self, memo: dict[int, Any]) -> Simulator:
        # a copy's state arrays are views of its own vector (a view copies as an array of its own)
        twin = object.__new__(type(self))
        memo[id(self)] = twin
        for name, value in self.__dict__.items():
            twin.__dict__[name] = copy.deepcopy(value, memo)
        twin._bind_state()
        return twin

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

    # -- what the compiled ticks change (unpacked on first look: :meth:`_sync`) --------------
    controller: _Synced[CascadeController] = _Synced(
        "_controller", "The cascade controller (its altitude integral as the last tick left it).")
    engine_mul: _Synced[list[float]] = _Synced(
        "_engine_mul", "ArduPilot's SIM_ENGINE_MUL per rotor (1: healthy); a list one may change in place.")
    u_cmd: _Synced[Vec4] = _Synced("_u_cmd", "U (thrust, three moments) commanded at the last control tick.")
    saturated: _Synced[bool] = _Synced("_saturated", "The mixer saturated at the last control tick.")
    reference: _Synced[Reference] = _Synced("_ref", "The reference of the last control tick.")
    disturbance_u: _Synced[Vec4] = _Synced("_disturbance_u", "The actuator disturbance of the last tick.")

    @property
    def rotor_cmd_omega_sq(self) -> tuple[float, ...]:
        """ω² commanded to each rotor at the last control tick."""
        if self._in_vectors:
            return tuple(self._kc.cmd_arr.tolist())
        return self._rotor_cmd_omega_sq

    @rotor_cmd_omega_sq.setter
    def rotor_cmd_omega_sq(self, cmd: tuple[float, ...]) -> None:
        self._sync()
        self._rotor_cmd_omega_sq = cmd

    # -- commands ---------------------------------------------------------------------------
    def arm(self) -> None:
        self._sync()
        if not self.armed:
            self.armed = True
            self._controller.reset()
            self._event(EventKind.ARMED)

    def disarm(self) -> None:
        self._sync()
        if self.armed:
            self.armed = False
            self._controller.reset()
            self._rotor_loss = None
            self._rotor_cmd_omega_sq = (0.0,) * self.n_rotors
            self._u_cmd = (0.0, 0.0, 0.0, 0.0)
            self._update_motor_targets()
            self._event(EventKind.DISARMED)

    def set_target(self, target: Target) -> None:
        """Position setpoint; a trajectory, while set, overrides it."""
        self._sync()
        self._target = target
        self._target_t0_s = self.time_s

    def set_trajectory(self, traj: Trajectory | None) -> None:
        """Follow ``traj`` with its time 0 at now; ``None`` returns to the target."""
        self._sync()
        self._traj = traj
        self._traj_t0_s = self.time_s

    def start_rotor_loss(self, lost_rotor: int, descent_speed_m_s: float | None = None) -> None:
        """Fly on the other rotors with the relaxed-hover law (sitl.rotor_loss) from the next
        control tick until disarmed: hold the present horizontal position, descend, motors off at
        touchdown. Raises :class:`sitl.rotor_loss.RotorLossError` if the vehicle has no such
        equilibrium."""
        self._sync()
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
        self._sync()
        if name not in ("normal", "pftc"):
            raise SimError(f"unknown controller {name!r} (normal, pftc)")
        self._pftc = name == "pftc"

    @property
    def controller_name(self) -> str:
        return "pftc" if self._pftc else "normal"

    def set_control_config(self, cfg: ControlConfig) -> None:
        """New gains and limits for the cascade; the altitude integrator carries over (no bump)."""
        self._sync()
        old = self._controller
        new = CascadeController(self.profile, cfg, old.dt_s)
        new.integral_m_s = old.integral_m_s
        self._controller = new
        self.scenario = self.scenario.replace(control=cfg)

    def set_noise(self, noise: NoiseConfig) -> None:
        """New noise powers from now on; the random streams continue (same seed, same run)."""
        self._sync()
        self._build_noise(noise)
        self.scenario = self.scenario.replace(noise=noise)

    def _build_noise(self, nz: NoiseConfig) -> None:
        self._sensor = (BandLimitedNoise(self._sensor_rng, nz.sensor_power, nz.sample_time_s)
                        if nz.has_sensor_noise else None)
        self._act = (BandLimitedNoise(self._act_rng, nz.actuator_power, nz.sample_time_s)
                     if nz.has_actuator_noise else None)
        if self._act is None:
            self._disturbance_u = (0.0, 0.0, 0.0, 0.0)

    def set_compensation(self, comp: Compensation) -> None:
        self._sync()
        eff = comp.effectiveness
        if eff is not None and len(eff) != self.n_rotors:
            raise SimError(f"effectiveness needs {self.n_rotors} entries, got {len(eff)}")
        self._comp = comp
        self._mixer = self.profile.mixer(eff)

    @property
    def compensation(self) -> Compensation:
        return self._comp

    def add_fault(self, fault: Fault) -> None:
        self._sync()
        if fault.target == "rotor" and not 1 <= fault.rotor <= self.n_rotors:
            raise SimError(f"rotor {fault.rotor} does not exist (1..{self.n_rotors})")
        self._faults.add(fault)

    def clear_faults(self, rotor: int | None = None) -> None:
        """Remove all faults (``None``) or those on one rotor."""
        self._sync()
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
        y = self.measurement_vector
        y_time_s = float(self._kc.kv[K.V_Y_TIME]) if self._in_vectors else self._y_time_s
        return Measurement(y_time_s, (y[0], y[1], y[2]), (y[3], y[4], y[5]),
                           (y[6], y[7], wrap_pi(y[8])), (y[9], y[10], y[11]))

    @property
    def measurement_vector(self) -> tuple[float, ...]:
        if self._in_vectors:
            return tuple(self._kc.kv[K.V_Y:K.V_Y + K.N_SENSOR].tolist())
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

    @property
    def has_events(self) -> bool:
        """Whether events wait for :meth:`pop_events`."""
        return bool(self._events)

    def pop_events(self) -> list[SimEvent]:
        ev = self._events
        self._events = []
        return ev

    # -- many ticks -------------------------------------------------------------------------
    def advance(self, n_ticks: int, recorder: RowRecorder | None = None, record_every: int = 0,
                stop_on_crash: bool = False, stop_on_event: bool = False) -> int:
        """Up to ``n_ticks`` ticks, as ``n_ticks`` calls of :meth:`step` would make them; events
        wait for :meth:`pop_events` as after :meth:`step`. After each tick whose count is a
        multiple of ``record_every`` (> 0) the state goes to ``recorder`` as
        :meth:`sitl.trace.TraceRecorder.record` takes it; with ``stop_on_crash`` it stops at the first such
        tick (every tick when ``record_every`` is 0) once crashed; with ``stop_on_event`` right
        after the first tick that raised an event. Returns the ticks advanced.

        Commands (arm, targets, faults, compensation, ...) act between calls, as between steps.
        """
        if n_ticks <= 0:
            return 0
        # in the vectors, the configuration is the one the last compiled call ran (every command
        # looks at the Simulator first, :meth:`_sync`): supported
        if self.use_kernel and (self._in_vectors or self._kernel_supported()):
            return self._advance_compiled(n_ticks, recorder, record_every, stop_on_crash, stop_on_event)
        done = 0
        n_events = len(self._events)
        while done < n_ticks:
            self.step()
            done += 1
            at_row = record_every > 0 and self.tick % record_every == 0
            if at_row and recorder is not None:
                recorder.record(self)
            if stop_on_crash and self.crashed and (at_row or record_every <= 0):
                break
            if stop_on_event and len(self._events) > n_events:
                break
        return done

    def advance_then(self, n_ticks: int, kernel: Any, extra: tuple[object, ...]) -> int:
        """``advance(n_ticks, stop_on_event=True)``, each compiled call made to ``kernel`` instead
        of :func:`sitl.sim_kernel.advance_ticks`: a compiled function that takes its arguments
        and then ``extra``, runs it, returns its answer, and may then do work of its own on the
        state it left (:func:`sitl.serve_kernel.advance_frame`). Returns the ticks advanced;
        -1 (nothing done) where this configuration does not run the compiled ticks."""
        if n_ticks <= 0 or not self.use_kernel or not (self._in_vectors or self._kernel_supported()):
            return -1
        return self._advance_compiled(n_ticks, None, 0, False, True, kernel, extra)

    def _kernel_supported(self) -> bool:
        """Whether the compiled ticks (:mod:`sitl.sim_kernel`) run this configuration: the
        cascade controller (normal or PFTC), no rotor-loss landing (its law runs per tick,
        :mod:`sitl.rotor_loss`), and no ``engine_mul`` (nor its shadow motors, which live until the
        next control tick after engine_mul returns to 1)."""
        return (self.controller_name in _KERNEL_CONTROLLERS and type(self._controller) is CascadeController
                and self._rotor_loss is None and self._omega_h_target is None
                and self._engine_mul.count(1.0) == len(self._engine_mul))

    def _advance_compiled(self, n_ticks: int, recorder: RowRecorder | None, record_every: int,
                          stop_on_crash: bool, stop_on_event: bool = False, kernel: Any = None,
                          extra: tuple[object, ...] = ()) -> int:
        kc = self._kc
        kim = kc.kim
        if not self._in_vectors and self._packed_key() != kc.packed:
            self._pack()
        else:
            # what the vectors hold is the state the last call left, but for the flags a caller
            # may set directly
            kim[_K_GND] = self.on_ground
            kim[_K_CRASH] = self.crashed
            kim[_K_ARMED] = self.armed
        # room for one tick's events only: the kernel returns after the first tick that has any
        ev = kc.ev_tick if stop_on_event else kc.ev_rows
        every = max(0, record_every)
        if every:
            rows = np.empty(((self.tick + n_ticks) // every - self.tick // every, kc.row_width))
        else:
            rows = kc.no_rows
        ki = kc.ki
        kv = kc.kv
        cfg = kc.cfg
        ft = self._faults.table
        sn = self._sensor
        an = self._act
        done = 0
        r0 = 0
        call = kernel or _advance_ticks or K.advance_ticks
        while done < n_ticks:
            d, why, nr, ne = call(
                n_ticks - done, ki, kv, cfg, ft, sn.block if sn is not None else _NO_BLOCK,
                an.block if an is not None else _NO_BLOCK, rows[r0:] if r0 else rows, every,
                stop_on_crash, ev, *extra)
            done += d
            r0 += nr
            if ne:
                for j in range(ne):
                    self._kernel_event(ev[j])
            if why != _X_DONE:
                if why == K.X_SENSOR_BLOCK and sn is not None:
                    sn.draw_block()
                    ki[K.K_SN_POS] = 0
                elif why == K.X_ACTUATOR_BLOCK and an is not None:
                    an.draw_block()
                    ki[K.K_AN_POS] = 0
                elif why == K.X_CRASHED:
                    break
            if stop_on_event and ne:
                break
        # the flags every caller looks at, at once; the rest when first looked at (_sync)
        self.tick = kim[_K_TICK]
        self.on_ground = kim[_K_GND] != 0
        self.crashed = kim[_K_CRASH] != 0
        self._faulted = kim[_K_FAULTED] != 0
        self._omega_h = None
        self._in_vectors = True
        if recorder is not None and r0:
            recorder.add_rows(rows[:r0], self.n_rotors)
        return done

    def _mixer_arrays(self) -> tuple[Mixer, np.ndarray, np.ndarray]:
        """The current mixer's inverse and collective direction as allocate_into's arrays."""
        m = self._kc.mix_arrays
        if m is None or m[0] is not self._mixer:
            mx = self._mixer
            m = (mx, np.array(mx.inverse, dtype=np.float64), np.array(mx.collective, dtype=np.float64))
            self._kc.mix_arrays = m
        return m

    def _packed_key(self) -> tuple[object, ...]:
        """What the compiled ticks' vectors were packed from: while it is unchanged (by identity
        for the objects, by value for the rest), the vectors still hold the state and the
        configuration, and packing them again (~8 µs) is skipped. Every command replaces one of
        these (a target, a noise, a mixer, a controller), changes the fault set's version or
        the tick."""
        return (self.tick, self._target, self._target_t0_s, self._traj, self._traj_t0_s, self._pftc,
                self._controller, self._controller.integral_m_s, self._sensor, self._act, self._comp,
                self._mixer, self._faults.version, self._rotor_cmd_omega_sq, self._u_cmd, self._saturated,
                self.scenario.contact)

    def _pack(self) -> None:
        """The Simulator's state and configuration into the compiled ticks' vectors, and the
        arrays the kernel reads (all but the noise blocks, which a call may replace)."""
        ki, kv = self._kc.ki, self._kc.kv
        faults = self._faults
        _, inv, coll = self._mixer_arrays()
        traj = self._traj
        traj_arrays = (traj.times_s, traj.pos_m, traj.yaw_rad) if traj is not None else _NO_TRAJ
        kc = self._kc
        kc.cfg = K.config_buffer(ki, (self._pc, self._cols, self._controller.gains, inv, coll, faults.mix,
                                      *traj_arrays))
        n_tick_ev = 2 * len(faults.faults) + K.CONTACT_EVENTS_PER_TICK
        if kc.ev_rows.shape[0] < n_tick_ev + _EVENT_ROWS:
            kc.ev_rows = np.zeros((n_tick_ev + _EVENT_ROWS, K.EVENT_FIELDS))
        kc.ev_tick = kc.ev_rows[:n_tick_ev]
        ki[K.K_TICK] = self.tick
        ki[K.K_GND] = self.on_ground
        ki[K.K_CRASH] = self.crashed
        ki[K.K_ARMED] = self.armed
        ki[K.K_SAT] = self._saturated
        ki[K.K_FAULTED] = self._faulted
        ki[K.K_CTRL_EVERY] = self._control_every
        ki[K.K_RK4] = self._rk4
        ki[K.K_NF] = len(self._faults.faults)
        ki[K.K_HZ] = self._physics_hz
        ki[K.K_HAS_TRAJ] = traj is not None
        if traj is not None:
            ki[K.K_TRAJ_K] = traj._segment
        kv[K.V_INT] = self._controller.integral_m_s
        kv[K.V_Y_TIME] = self._y_time_s
        kv[K.V_DT] = self.dt_s
        kv[K.V_WEIGHT] = self._weight_n
        kv[K.V_FLOOR] = self._ground_floor_m
        ct = self.scenario.contact
        kv[K.V_CRASH_V] = ct.crash_speed_m_s
        kv[K.V_CRASH_TILT] = ct.crash_tilt_rad
        kv[K.V_B] = self._faults.thrust_coeff_n_s2
        mx = self._mixer
        kv[K.V_W2LO] = mx.omega_sq_min
        kv[K.V_W2HI] = mx.omega_sq_max
        kv[K.V_TRAJ_T0] = self._traj_t0_s
        kv[K.V_TGT_T0] = self._target_t0_s
        kv[K.V_SCALE:K.V_SCALE + 4] = self._controller.pftc_scale if self._pftc else (1.0, 1.0, 1.0, 1.0)
        kv[K.V_UOFF:K.V_UOFF + 4] = self._comp.u_offset
        tg = self._target
        kv[K.V_TGT:K.V_TGT + 7] = (*tg.pos_m, *tg.vel_m_s, tg.yaw_rad)
        kv[K.V_Y:K.V_Y + 12] = self._y
        ref = self._ref
        kv[K.V_REF:K.V_REF + 7] = (*ref.pos_m, *ref.vel_m_s, ref.yaw_rad)
        kv[K.V_UCMD:K.V_UCMD + 4] = self._u_cmd
        kv[K.V_DIST:K.V_DIST + 4] = self._disturbance_u
        self._kc.cmd_arr[:] = self._rotor_cmd_omega_sq
        for nz, on, pos, nxt, ts, val, std in ((self._sensor, K.K_SN_ON, K.K_SN_POS, K.V_SN_NEXT, K.V_SN_TS,
                                                 K.V_SN_VAL, K.V_SN_STD),
                                                (self._act, K.K_AN_ON, K.K_AN_POS, K.V_AN_NEXT, K.V_AN_TS,
                                                 K.V_AN_VAL, K.V_AN_STD)):
            ki[on] = nz is not None
            if nz is not None:
                ki[pos] = nz.pos
                kv[nxt] = nz.next_due_s
                kv[ts] = nz.sample_time_s
                kv[val:val + len(nz.value)] = nz.value
                kv[std:std + len(nz.value)] = nz.std

    def _sync(self) -> None:
        """The compiled ticks' vectors, if they hold newer state, into the Simulator's attributes
        (every method that reads or changes them calls this first, so a command between two
        compiled calls always finds the Simulator as :meth:`step` would have left it)."""
        if self._in_vectors:
            self._in_vectors = False
            self._unpack()
            self._kc.packed = self._packed_key()

    def _unpack(self) -> None:
        """The compiled ticks' vectors back into the attributes :meth:`_advance_compiled` leaves
        to the first look (the tick and the contact and fault flags it sets itself)."""
        k = self._kc.ki.tolist()
        v = self._kc.kv.tolist()
        self._saturated = k[K.K_SAT] != 0
        if self._traj is not None:
            self._traj._segment = k[K.K_TRAJ_K]
        self._controller.integral_m_s = v[K.V_INT]
        self._y_time_s = v[K.V_Y_TIME]
        self._y = tuple(v[K.V_Y:K.V_Y + 12])
        r = K.V_REF
        self._ref = Reference((v[r], v[r + 1], v[r + 2]), (v[r + 3], v[r + 4], v[r + 5]), v[r + 6])
        self._u_cmd = (v[K.V_UCMD], v[K.V_UCMD + 1], v[K.V_UCMD + 2], v[K.V_UCMD + 3])
        self._rotor_cmd_omega_sq = tuple(self._kc.cmd_arr.tolist())
        for nz, pos, nxt, val in ((self._sensor, K.K_SN_POS, K.V_SN_NEXT, K.V_SN_VAL),
                                  (self._act, K.K_AN_POS, K.V_AN_NEXT, K.V_AN_VAL)):
            if nz is not None:
                nz.pos = k[pos]
                nz.next_due_s = v[nxt]
                nz.value = tuple(v[val:val + len(nz.value)])
        if self._act is not None:
            d = K.V_DIST
            self._disturbance_u = (v[d], v[d + 1], v[d + 2], v[d + 3])

    def _kernel_event(self, row: np.ndarray) -> None:
        """One event row of the compiled ticks (code, tick, a, b) as the SimEvent step() makes."""
        code, tick_f, a, b = row.tolist()
        tick = int(tick_f)
        code = int(code)
        if code == K.EV_LIFTOFF:
            kind, detail = EventKind.LIFTOFF, _liftoff_detail(a)
        elif code == K.EV_TOUCHDOWN:
            kind, detail = EventKind.TOUCHDOWN, _touchdown_detail(a, b)
        elif code == K.EV_CRASH:
            kind, detail = EventKind.CRASH, _crash_detail(a, b)
        else:
            kind = EventKind.FAULT_START if code == K.EV_FAULT_START else EventKind.FAULT_END
            detail = self._fault_detail(int(a))
        self._events.append(SimEvent(tick, tick / self._physics_hz, kind, detail))

    def _fault_detail(self, k: int) -> str:
        return f"fault {k}: {self._faults.describe(k)}"

    # -- the tick ---------------------------------------------------------------------------
    def step(self) -> None:
        """Exactly one physics tick."""
        if self._in_vectors:
            self._sync()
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
            # the previous tick's own time, not t - dt: their rounding differs, and an edge on a
            # tick would then fall in two consecutive windows (or in none)
            for kind, k in faults.edges((tick - 1) / self._physics_hz, t):
                self._event(EventKind(kind), self._fault_detail(k))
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
            self._disturbance_u = (d[0], d[1], d[2], d[3])
            e0, e1, e2, e3 = d[0], d[1], d[2], d[3]
        # (2) motor lag, (3) faults after the motors (on ω²; the motor state stays healthy),
        # (4) eq. 1 and the ground test: compiled (sitl.physics.plant_tick, sitl.faults)
        on_ground = self.on_ground
        weight = self._weight_n
        min_thrust = weight if on_ground else -math.inf
        if faulted:
            u_t = faulted_plant_tick(self._s, om, self._omega_target, self._w2_buf, self._cols, self._pc,
                                      faults.table, len(faults.faults), t, faults.thrust_coeff_n_s2,
                                     self._chan_buf, self._prod_buf, e0, e1, e2, e3, min_thrust, self._rk4)
        else:
            u_t = plant_tick(self._s, om, self._omega_target, self._w2_buf, self._cols, self._pc, True,
                             False, e0, e1, e2, e3, min_thrust, self._rk4)
        if on_ground:
            if u_t > weight:
                self.on_ground = False
                self._event(EventKind.LIFTOFF, _liftoff_detail(u_t))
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
        self._ref = ref
        if not self.armed:
            self._rotor_cmd_omega_sq = (0.0,) * self.n_rotors
            self._u_cmd = (0.0, 0.0, 0.0, 0.0)
            return
        rl = self._rotor_loss
        if rl is not None:
            # controller selection: the rotor-loss law replaces the cascade, the compensation and
            # the mixer; it turns the motors off at touchdown and the vehicle disarms
            self._rotor_cmd_omega_sq, self._u_cmd = rl.update(self._y, self.on_ground)
            self._saturated = False
            if rl.landed:
                self.disarm()
            return
        integrate = not self.on_ground and not self._saturated
        un = self._controller.update(self._y, ref, integrate, self._pftc)
        o = self._comp.u_offset
        u = (un[0] + o[0], un[1] + o[1], un[2] + o[2], un[3] + o[3])
        self._u_cmd = u
        mix = self._mixer.allocate(u)
        self._saturated = mix.saturated
        self._rotor_cmd_omega_sq = mix.omega_sq_cmd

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
        cmd = self._rotor_cmd_omega_sq
        mul = self._engine_mul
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
        self._event(EventKind.TOUCHDOWN, _touchdown_detail(speed, tilt))
        if speed > ct.crash_speed_m_s or tilt > ct.crash_tilt_rad:
            self.crashed = True
            self._event(EventKind.CRASH, _crash_detail(speed, tilt))
        self.on_ground = True
        self._controller.reset()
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


#: the compiled ticks' stand-ins for what a Simulator may lack (a trajectory, a noise block)
_NO_TRAJ = (np.zeros(1), np.zeros((1, 3)), np.zeros(1))
_NO_BLOCK = np.zeros(0)

_per_tick_kernels_ready = False
_compiled_ticks_ready = False
#: the compiled ticks as Simulator.advance calls them (set by _load_kernels)
_advance_ticks: Any = None


def _load_kernels(per_tick: bool = True, compiled_ticks: bool = True) -> None:
    """Load (or compile) the kernels of :meth:`Simulator.step` (``per_tick``) and of the compiled
    ticks (``compiled_ticks``) once per process; numba would otherwise load each at its first
    call, inside a tick."""
    global _per_tick_kernels_ready, _compiled_ticks_ready
    if compiled_ticks and not _compiled_ticks_ready:
        K.load_kernel()
        _compiled_ticks_ready = True
        global _advance_ticks
        # bound once: the ahead-of-time function without the per-call check of its 27 argument
        # types (Simulator.advance passes exactly the declared ones), else numba's dispatcher
        _advance_ticks = fast_callable(K.advance_ticks)
    if per_tick and not _per_tick_kernels_ready:
        _load_per_tick_kernels()
        _per_tick_kernels_ready = True


def _load_per_tick_kernels() -> None:
    load_kernels()
    from sitl.faults import NF
    from sitl.physics import N_CONST

    n = 4
    om = np.ones(n)
    ft = np.zeros((1, NF))
    ft[0, -1] = np.nan
    faulted_plant_tick(np.zeros(12), om, om.copy(), om.copy(), np.zeros((5, n)), np.ones(N_CONST), ft, 1,
                       0.0, 1.0, np.zeros(4), np.zeros(4), 0.0, 0.0, 0.0, 0.0, -math.inf, True)
    apply_faults(ft, 1, 0.0, om, 1.0, np.zeros((5, n)), np.zeros(4), np.zeros(4))
    # the laws of the control tick, with the argument types the tick passes
    cascade_law(np.ones(N_GAINS), (0.0,) * 12, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, True, 1.0, 1.0, 1.0,
                1.0)
    reference_at(0.0, np.zeros(1), np.zeros((1, 3)), np.zeros(1), 0)
    allocate_into(1.0, 0.0, 0.0, 0.0, np.ones((n, 4)), np.ones(n), 0.0, 0.5, om, np.zeros((4, n)))
    next_sample_s(0.0, 1.0)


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
