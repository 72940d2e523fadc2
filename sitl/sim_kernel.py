"""The Simulator's ticks as one compiled call: many physics ticks between two looks from Python.

Owns: :func:`advance_ticks` (ticks of :meth:`sitl.sim.Simulator.step`, tick for tick: the control
schedule, sensor noise, the reference, the cascade law with PFTC and the compensation, the
mixer, motor lag, faults after the motors, actuator disturbance, eq. 1, ground contact, fault
edges and contact events as codes, trace rows at the output rate), the layout of its state
vectors (``K_*`` integers, ``V_*`` floats), its event and exit codes, and
:func:`faulted_plant_tick` (the plant tick with faults acting, which the per-tick path runs too).
Must not touch: any law (each is called, not copied: :func:`sitl.control.cascade_law`,
:func:`sitl.trajectory.reference_at`, :func:`companion.model.mixer.allocate_into`,
:func:`sitl.faults.apply_faults`, :func:`sitl.physics.plant_tick`, :func:`sitl.noise.next_sample_s`),
Python objects, random generators (the noise draws come in as blocks; the kernel returns when a
block is used up, and the caller draws the next one exactly when :class:`sitl.noise.BandLimitedNoise`
would), strings, I/O.

Why a separate kernel rather than the batched one (:mod:`sitl.batch`): the batch carries the
attitude's sin/cos across ticks and compiles with fast-math, so its flights agree with the
Simulator's to ~1e-12; this kernel is compiled exact and calls the same compiled plant step as
``Simulator.step`` with the same arguments, so its flights are the per-tick path's to the bit
(tests/unit/test_sitl_sim.py).

What it does not do (the Simulator runs those per tick in Python, :meth:`Simulator._kernel_supported`):
controllers other than the cascade, ``engine_mul`` (its shadow motors and PWM mapping).
"""

from __future__ import annotations

import math

import numpy as np

from companion.model.jit import jit
from companion.model.mixer import allocate_into
from sitl.control import N_GAINS, cascade_law
from sitl.faults import F_END, F_START, NF, apply_faults
from sitl.noise import DUE_SLACK_S, next_sample_s
from sitl.physics import C_ALPHA, N_CONST, motor_lag, plant_tick
from sitl.trajectory import reference_at

# -- integer state (int64 vector): what changes, then the configuration of this call -------------
(K_TICK, K_GND, K_CRASH, K_ARMED, K_SAT, K_FAULTED, K_TRAJ_K, K_SN_POS, K_AN_POS,
 K_CTRL_EVERY, K_RK4, K_HAS_TRAJ, K_SN_ON, K_AN_ON, K_NF, K_HZ) = range(16)
# -- where each array lives in the two float buffers (:func:`state_offsets`, :func:`config_buffer`):
# -- the rotors; in ``kv`` after its scalars and vectors: the true state, each rotor's ω, its
# -- target, the effective ω², the channel offsets and products, the command, the mixer's scratch;
# -- in ``cfg``: the plant's constants and columns, the gains, the mixer's inverse and collective,
# -- the faults' mix, the trajectory's times, positions, yaws (and its length)
(K_N, K_O_S, K_O_OM, K_O_OMT, K_O_W2, K_O_CHAN, K_O_PROD, K_O_CMD, K_O_WORK,
 K_O_PC, K_O_COLS, K_O_GAINS, K_O_INV, K_O_COLL, K_O_FMIX, K_O_TT, K_O_TP, K_O_TYAW,
 K_TRAJ_N) = range(16, 35)
N_KI = 35

# -- float state (float64 vector): scalars, then vectors (each offset from the sizes before it) --
(V_INT,        # altitude integral [m s]
 V_Y_TIME,     # time of the last measurement [s]
 V_SN_NEXT,    # next sensor-noise sample instant [s]
 V_AN_NEXT,    # next actuator-noise sample instant [s]
 V_DT,         # physics step [s]
 V_WEIGHT,     # weight [N]: a grounded vehicle lifts off above it
 V_FLOOR,      # a descending target stops here [m]
 V_CRASH_V,    # touchdown faster than this is a crash [m/s]
 V_CRASH_TILT,  # touchdown tilted more than this is a crash [rad]
 V_B,          # thrust coefficient [N s²] (rotor offsets in N)
 V_W2LO,       # mixer's ω² limits [rad²/s²]
 V_W2HI,
 V_SN_TS,      # sensor-noise sample time [s]
 V_AN_TS,      # actuator-noise sample time [s]
 V_TRAJ_T0,    # trajectory's time 0 [s]
 V_TGT_T0,     # when the target was set [s]
 ) = range(16)
V_SCALE = 16                # 4: PFTC scales of (U_T, U_phi, U_theta, U_psi), 1 for normal
V_UOFF = V_SCALE + 4        # 4: compensation offsets added to U
V_TGT = V_UOFF + 4          # 7: target position, velocity, yaw
V_Y = V_TGT + 7             # 12: the last measurement
V_REF = V_Y + 12            # 7: the reference of the last control tick (position, velocity, yaw)
V_UCMD = V_REF + 7          # 4: U commanded at the last control tick
V_DIST = V_UCMD + 4         # 4: actuator disturbance of the last tick
V_SN_VAL = V_DIST + 4       # 12: held sensor-noise value
V_AN_VAL = V_SN_VAL + 12    # 4: held actuator-noise value
V_SN_STD = V_AN_VAL + 4     # 12: sensor-noise standard deviations
V_AN_STD = V_SN_STD + 12    # 4: actuator-noise standard deviations
N_KV = V_AN_STD + 4

N_SENSOR = 12
N_CHANNELS = 4

# -- events as codes: rows of (code, tick, a, b) ------------------------------------------------
#: a: U_T [N]
EV_LIFTOFF = 1
#: a: vertical speed [m/s], b: tilt [rad]
EV_TOUCHDOWN = 2
#: a: vertical speed [m/s], b: tilt [rad]
EV_CRASH = 3
#: a: the fault's index
EV_FAULT_START = 4
EV_FAULT_END = 5
EVENT_FIELDS = 4
#: events one tick can raise besides the fault edges (liftoff, or touchdown and crash)
CONTACT_EVENTS_PER_TICK = 2

# -- why a call returned -------------------------------------------------------------------------
X_DONE = 0            # all ticks advanced
X_EVENTS_FULL = 1     # the event buffer might not hold the next tick's events
X_SENSOR_BLOCK = 2    # the next tick draws sensor noise past the block: draw a new block
X_ACTUATOR_BLOCK = 3  # the same for the actuator noise
X_CRASHED = 4         # crashed, at a row boundary (stop_on_crash)

# -- trace row columns (sitl.trace.Trace's arrays in their order) -------------------------------
#: (sitl.trace.row_widths gives the same widths; the rotor vectors follow R_CMD)
R_TIME, R_STATE, R_MEAS, R_REF, R_UCMD, R_CMD = 0, 1, 13, 25, 28, 32
#: per row after R_CMD: five rotor vectors (command, speed, effective ω², ω² offset,
#: effectiveness), the U offset, and the flags armed, on the ground, crashed
ROTOR_VECTORS, N_FLAGS = 5, 3


def row_width(n_rotors: int) -> int:
    """Columns of one trace row (:func:`sitl.trace.row_widths` summed)."""
    return R_CMD + ROTOR_VECTORS * n_rotors + N_CHANNELS + N_FLAGS


@jit(aot=("f8(f8[::1], f8[::1], f8[::1], f8[::1], f8[:, ::1], f8[::1], f8[:, ::1], i8, f8, f8, "
          "f8[::1], f8[::1], f8, f8, f8, f8, f8, b1)"))
def faulted_plant_tick(s: np.ndarray, om: np.ndarray, om_target: np.ndarray, w2: np.ndarray,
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


@jit(exact=True, inline=True)
def _write_row(rows: np.ndarray, j: int, t: float, s: np.ndarray, kv: np.ndarray, cmd: np.ndarray,
               om: np.ndarray, w2: np.ndarray, chan: np.ndarray, fmix: np.ndarray, faulted: bool,
               armed: bool, gnd: bool, crashed: bool) -> None:
    """One trace row as :meth:`sitl.trace.TraceRecorder.record` takes it from the Simulator
    (its ``truth()`` included, :func:`fault_truth_into`)."""
    n = om.shape[0]
    rows[j, R_TIME] = t
    for i in range(12):
        rows[j, R_STATE + i] = s[i]
        rows[j, R_MEAS + i] = kv[V_Y + i]
    for i in range(3):
        rows[j, R_REF + i] = kv[V_REF + i]
    for i in range(4):
        rows[j, R_UCMD + i] = kv[V_UCMD + i]
    r_om = R_CMD + n
    r_eff = r_om + n
    r_fu = r_eff + n
    r_flags = r_fu + 4 + 2 * n
    for i in range(n):
        rows[j, R_CMD + i] = cmd[i]
        rows[j, r_om + i] = om[i]
        rows[j, r_eff + i] = w2[i] if faulted else om[i] * om[i]
    fault_truth_into(rows[j], r_fu, om, w2, chan, fmix, faulted)
    rows[j, r_flags] = 1.0 if armed else 0.0
    rows[j, r_flags + 1] = 1.0 if gnd else 0.0
    rows[j, r_flags + 2] = 1.0 if crashed else 0.0


@jit(exact=True, inline=True)
def fault_truth_into(dst: np.ndarray, at: int, om: np.ndarray, w2: np.ndarray, chan: np.ndarray,
                     fmix: np.ndarray, faulted: bool) -> None:
    """:meth:`sitl.sim.Simulator.truth` of the state the compiled ticks left into ``dst`` from
    ``at`` on: the U offset (4), each rotor's ω² offset (n), its effectiveness (n). Healthy when
    nothing is faulted; else eq. 5 of the effective ω² minus that of the healthy ω² (summed left
    to right as ``Mixer.forward`` does) plus the channel offsets, and per rotor effective minus
    healthy ω² and their ratio."""
    n = om.shape[0]
    r_off = at + 4
    r_e = r_off + n
    for i in range(n):
        if faulted:
            h = om[i] * om[i]
            e = w2[i]
            dst[r_off + i] = e - h
            dst[r_e + i] = e / h if h > _STOPPED_OMEGA_SQ else 1.0
        else:
            dst[r_off + i] = 0.0
            dst[r_e + i] = 1.0
    for k in range(4):
        if faulted:
            fe = 0.0
            fh = 0.0
            for i in range(n):
                fe += fmix[k, i] * w2[i]
                fh += fmix[k, i] * (om[i] * om[i])
            dst[at + k] = fe + chan[k] - fh
        else:
            dst[at + k] = 0.0


#: a healthy rotor at or below this ω² [rad²/s²] is stopped: its effectiveness is reported as 1
_STOPPED_OMEGA_SQ = 1e-9


#: :func:`advance_ticks`' argument types as the Simulator passes them (numba's signature syntax);
#: a kernel that takes them first and then more (sitl.serve_kernel) declares them from here
ADVANCE_TICKS_ARGS = ("i8, i8[::1], f8[::1], f8[::1], f8[:, ::1], f8[::1], f8[::1], f8[:, ::1], i8, b1, "
                      "f8[:, ::1]")
#: what it returns: ticks advanced, why it returned, rows written, events written
ADVANCE_TICKS_RETURNS = "UniTuple(i8, 4)"


#: the rows of the plant's columns (sitl.physics.PhysicsParams.kernel_columns): eq. 5's, then the spins
COLS_ROWS = N_CHANNELS + 1
#: a trajectory position's coordinates
TRAJ_AXES = 3


def _state_parts(n_rotors: int) -> tuple[tuple[int, int], ...]:
    """(offset index in ``ki``, length) of each state array in ``kv``, in their order."""
    n = n_rotors
    return ((K_O_S, N_SENSOR), (K_O_OM, n), (K_O_OMT, n), (K_O_W2, n), (K_O_CHAN, N_CHANNELS),
            (K_O_PROD, N_CHANNELS), (K_O_CMD, n), (K_O_WORK, N_CHANNELS * n))


def state_offsets(ki: np.ndarray, n_rotors: int) -> int:
    """The rotors and where each state array starts in ``kv`` into ``ki`` (``K_N``, ``K_O_S`` ..
    ``K_O_WORK``); returns the length of ``kv``."""
    o = N_KV
    ki[K_N] = n_rotors
    for k, size in _state_parts(n_rotors):
        ki[k] = o
        o += size
    return o


def state_views(ki: np.ndarray, kv: np.ndarray) -> tuple[np.ndarray, ...]:
    """The views of ``kv`` :func:`state_offsets` laid out: the true state, ω, its target, the
    effective ω², the channel offsets and products, the command, the mixer's scratch (4, n)."""
    n = int(ki[K_N])
    views = [kv[ki[k]:ki[k] + size] for k, size in _state_parts(n)]
    views[-1] = views[-1].reshape(N_CHANNELS, n)
    return tuple(views)


def config_buffer(ki: np.ndarray, parts: tuple[np.ndarray, ...]) -> np.ndarray:
    """The compiled ticks' configuration arrays (read, never written) in one vector, their
    offsets into ``ki``: ``parts`` are the plant's constants and columns, the gains, the mixer's
    inverse and collective, the faults' mix, the trajectory's times, positions and yaws. (The
    fault table is no part of it: a stuck rotor's frozen ω² is kept in it.)"""
    o = 0
    for k, a in zip((K_O_PC, K_O_COLS, K_O_GAINS, K_O_INV, K_O_COLL, K_O_FMIX, K_O_TT, K_O_TP, K_O_TYAW),
                    parts, strict=True):
        ki[k] = o
        o += a.size
    ki[K_TRAJ_N] = parts[-1].shape[0]
    return np.concatenate([a.ravel() for a in parts])


@jit(exact=True, inline=True)
def kernel_arrays(ki: np.ndarray, kv: np.ndarray, cfg: np.ndarray) -> tuple[np.ndarray, ...]:
    """The arrays in ``kv`` and ``cfg`` (their offsets in ``ki``): s, om, omt, w2, chan, prod,
    cmd, work, pc, cols, gains, inv, coll, fmix, traj_t, traj_p, traj_yaw."""
    n = ki[K_N]
    m = ki[K_TRAJ_N]
    nc = N_CHANNELS
    o = ki[K_O_WORK]
    work = kv[o:o + nc * n].reshape((nc, n))
    o = ki[K_O_COLS]
    cols = cfg[o:o + COLS_ROWS * n].reshape((COLS_ROWS, n))
    o = ki[K_O_INV]
    inv = cfg[o:o + n * nc].reshape((n, nc))
    o = ki[K_O_FMIX]
    fmix = cfg[o:o + nc * n].reshape((nc, n))
    o = ki[K_O_TP]
    traj_p = cfg[o:o + m * TRAJ_AXES].reshape((m, TRAJ_AXES))
    return (kv[ki[K_O_S]:ki[K_O_S] + N_SENSOR], kv[ki[K_O_OM]:ki[K_O_OM] + n],
            kv[ki[K_O_OMT]:ki[K_O_OMT] + n], kv[ki[K_O_W2]:ki[K_O_W2] + n],
            kv[ki[K_O_CHAN]:ki[K_O_CHAN] + nc], kv[ki[K_O_PROD]:ki[K_O_PROD] + nc],
            kv[ki[K_O_CMD]:ki[K_O_CMD] + n], work, cfg[ki[K_O_PC]:ki[K_O_PC] + N_CONST], cols,
            cfg[ki[K_O_GAINS]:ki[K_O_GAINS] + N_GAINS], inv,
            cfg[ki[K_O_COLL]:ki[K_O_COLL] + n], fmix, cfg[ki[K_O_TT]:ki[K_O_TT] + m], traj_p,
            cfg[ki[K_O_TYAW]:ki[K_O_TYAW] + m])


@jit(exact=True, aot=f"{ADVANCE_TICKS_RETURNS}({ADVANCE_TICKS_ARGS})")
def advance_ticks(n_ticks: int, ki: np.ndarray, kv: np.ndarray, cfg: np.ndarray, ft: np.ndarray,
                  sn_block: np.ndarray, an_block: np.ndarray, rows: np.ndarray, row_every: int,
                  stop_on_crash: bool, ev: np.ndarray) -> tuple[int, int, int, int]:
    """Up to ``n_ticks`` ticks of ``Simulator.step`` on the state in ``ki``/``kv`` (layouts
    above; ``kv`` also holds the Simulator's own arrays, its true state, rotors and command, as
    its views), the configuration in ``cfg`` (:func:`config_buffer`) and the fault table ``ft``,
    updated in place. Two vectors and not each array, because every array argument a call from
    Python unboxes costs ~1 µs in a process woken with cold caches (the paced endpoint's, a
    hundred times a second).

    After each tick whose count is a multiple of ``row_every`` (> 0) a trace row goes into
    ``rows``; events go into ``ev`` as (code, tick, a, b). Returns (ticks advanced, why it
    returned: ``X_*``, rows written, events written). A return before ``n_ticks`` leaves the
    state between two ticks, so the caller may act and call again.
    """
    (s, om, omt, w2, chan, prod, cmd, work, pc, cols, gains, inv, coll, fmix, traj_t, traj_p,
     traj_yaw) = kernel_arrays(ki, kv, cfg)
    ce = ki[K_CTRL_EVERY]
    hz = ki[K_HZ]
    rk4 = ki[K_RK4] != 0
    nf = ki[K_NF]
    has_traj = ki[K_HAS_TRAJ] != 0
    sn_on = ki[K_SN_ON] != 0
    an_on = ki[K_AN_ON] != 0
    tick = ki[K_TICK]
    gnd = ki[K_GND] != 0
    crashed = ki[K_CRASH] != 0
    armed = ki[K_ARMED] != 0
    sat = ki[K_SAT] != 0
    faulted = ki[K_FAULTED] != 0
    tk = ki[K_TRAJ_K]
    sn_pos = ki[K_SN_POS]
    an_pos = ki[K_AN_POS]
    weight = kv[V_WEIGHT]
    b = kv[V_B]
    integral = kv[V_INT]
    n = om.shape[0]
    n_ev_max = ev.shape[0]
    code = X_DONE
    done = 0
    nr = 0
    ne = 0
    while done < n_ticks:
        t = tick / hz
        control = tick % ce == 0
        # -- a noise block used up, or a full event buffer: back to the caller before the tick
        if control and sn_on and t + DUE_SLACK_S >= kv[V_SN_NEXT] and sn_pos + N_SENSOR > sn_block.shape[0]:
            code = X_SENSOR_BLOCK
            break
        if (an_on and not crashed and t + DUE_SLACK_S >= kv[V_AN_NEXT]
                and an_pos + N_CHANNELS > an_block.shape[0]):
            code = X_ACTUATOR_BLOCK
            break
        if ne + 2 * nf + CONTACT_EVENTS_PER_TICK > n_ev_max:
            code = X_EVENTS_FULL
            break
        if control:
            # -- (1) measurement, reference, controller, mixer (Simulator._control)
            if sn_on:
                sn_pos = _noise_at(kv, t, sn_block, sn_pos, N_SENSOR, V_SN_VAL, V_SN_STD, V_SN_NEXT, V_SN_TS)
                for i in range(12):
                    kv[V_Y + i] = s[i] + kv[V_SN_VAL + i]
            else:
                for i in range(12):
                    kv[V_Y + i] = s[i]
            kv[V_Y_TIME] = t
            if has_traj:
                (kv[V_REF], kv[V_REF + 1], kv[V_REF + 2], kv[V_REF + 3], kv[V_REF + 4], kv[V_REF + 5],
                 kv[V_REF + 6], tk) = reference_at(t - kv[V_TRAJ_T0], traj_t, traj_p, traj_yaw, tk)
            else:
                _target_reference(kv, t)
            if not armed:
                for i in range(n):
                    cmd[i] = 0.0
                for i in range(4):
                    kv[V_UCMD + i] = 0.0
            else:
                integrate = not gnd and not sat
                u0, u1, u2, u3, integral = cascade_law(
                    gains, kv[V_Y:V_Y + 12], kv[V_REF], kv[V_REF + 1], kv[V_REF + 2], kv[V_REF + 3],
                    kv[V_REF + 4], kv[V_REF + 5], kv[V_REF + 6], integral, integrate, kv[V_SCALE],
                    kv[V_SCALE + 1], kv[V_SCALE + 2], kv[V_SCALE + 3])
                u0 = u0 + kv[V_UOFF]
                u1 = u1 + kv[V_UOFF + 1]
                u2 = u2 + kv[V_UOFF + 2]
                u3 = u3 + kv[V_UOFF + 3]
                kv[V_UCMD], kv[V_UCMD + 1], kv[V_UCMD + 2], kv[V_UCMD + 3] = u0, u1, u2, u3
                sat, _, _ = allocate_into(u0, u1, u2, u3, inv, coll, kv[V_W2LO], kv[V_W2HI], cmd, work)
            # Simulator._update_motor_targets without engine_mul
            for i in range(n):
                omt[i] = math.sqrt(cmd[i]) if cmd[i] > 0.0 else 0.0
        faulted = False
        for k in range(nf):
            if t >= ft[k, F_START] and t < ft[k, F_END]:
                faulted = True
                break
        if nf > 0:
            t_prev = (tick - 1) / hz  # Simulator.step's rule: the previous tick's own time
            for k in range(nf):
                if t_prev < ft[k, F_START] <= t:
                    _event(ev, ne, EV_FAULT_START, tick, k, 0.0)
                    ne += 1
                if t_prev < ft[k, F_END] <= t:
                    _event(ev, ne, EV_FAULT_END, tick, k, 0.0)
                    ne += 1
        if crashed:
            # (2) the motors still follow their commands; (3) the faults still act (truth)
            motor_lag(om, omt, pc[C_ALPHA])
            if faulted:
                for i in range(n):
                    w2[i] = om[i] * om[i]
                apply_faults(ft, nf, t, w2, b, fmix, chan, prod)
        else:
            e0 = e1 = e2 = e3 = 0.0
            if an_on:
                an_pos = _noise_at(kv, t, an_block, an_pos, N_CHANNELS, V_AN_VAL, V_AN_STD, V_AN_NEXT,
                                   V_AN_TS)
                for i in range(N_CHANNELS):
                    kv[V_DIST + i] = kv[V_AN_VAL + i]
                e0, e1, e2, e3 = kv[V_DIST], kv[V_DIST + 1], kv[V_DIST + 2], kv[V_DIST + 3]
            min_thrust = weight if gnd else -math.inf
            if faulted:
                u_t = faulted_plant_tick(s, om, omt, w2, cols, pc, ft, nf, t, b, chan, prod, e0, e1, e2, e3,
                                         min_thrust, rk4)
            else:
                u_t = plant_tick(s, om, omt, w2, cols, pc, True, False, e0, e1, e2, e3, min_thrust, rk4)
            airborne = True
            if gnd:
                if u_t > weight:
                    gnd = False
                    _event(ev, ne, EV_LIFTOFF, tick, u_t, 0.0)
                    ne += 1
                else:
                    airborne = False
            if airborne and s[2] <= 0.0:
                # -- (5) touchdown (Simulator._touchdown)
                speed = -s[5]
                tilt = math.acos(max(-1.0, min(1.0, math.cos(s[6]) * math.cos(s[7]))))
                _event(ev, ne, EV_TOUCHDOWN, tick, speed, tilt)
                ne += 1
                if speed > kv[V_CRASH_V] or tilt > kv[V_CRASH_TILT]:
                    crashed = True
                    _event(ev, ne, EV_CRASH, tick, speed, tilt)
                    ne += 1
                gnd = True
                integral = 0.0
                s[2] = 0.0
                s[3] = s[4] = s[5] = 0.0
                s[9] = s[10] = s[11] = 0.0
                if not crashed:
                    s[6] = s[7] = 0.0  # the legs level it
        tick += 1
        done += 1
        if row_every > 0 and tick % row_every == 0:
            _write_row(rows, nr, tick / hz, s, kv, cmd, om, w2, chan, fmix, faulted, armed, gnd, crashed)
            nr += 1
            if stop_on_crash and crashed:
                code = X_CRASHED
                break
        elif row_every <= 0 and stop_on_crash and crashed:
            code = X_CRASHED
            break
    ki[K_TICK] = tick
    ki[K_GND] = 1 if gnd else 0
    ki[K_CRASH] = 1 if crashed else 0
    ki[K_SAT] = 1 if sat else 0
    ki[K_FAULTED] = 1 if faulted else 0
    ki[K_TRAJ_K] = tk
    ki[K_SN_POS] = sn_pos
    ki[K_AN_POS] = an_pos
    kv[V_INT] = integral
    return done, code, nr, ne


@jit(exact=True, inline=True)
def _noise_at(kv: np.ndarray, t: float, block: np.ndarray, pos: int, n: int, val: int, std: int, nxt: int,
              ts: int) -> int:
    """:meth:`sitl.noise.BandLimitedNoise.at` on the vectors: a new held value (``n`` channels
    at ``kv[val:]``, scaled by ``kv[std:]``) from the block when t reached the sample instant
    ``kv[nxt]``; returns the draws of the block used."""
    if t + DUE_SLACK_S >= kv[nxt]:
        for i in range(n):
            kv[val + i] = kv[std + i] * block[pos + i]
        pos += n
        kv[nxt] = next_sample_s(t, kv[ts])
    return pos


@jit(exact=True, inline=True)
def _event(ev: np.ndarray, j: int, code: int, tick: int, a: float, b: float) -> None:
    ev[j, 0] = code
    ev[j, 1] = tick
    ev[j, 2] = a
    ev[j, 3] = b


@jit(exact=True, inline=True)
def _target_reference(kv: np.ndarray, t: float) -> None:
    """Simulator._reference without a trajectory: the target, moved at its velocity since it
    was set, a descent stopping at the floor."""
    px, py, pz = kv[V_TGT], kv[V_TGT + 1], kv[V_TGT + 2]
    vx, vy, vz = kv[V_TGT + 3], kv[V_TGT + 4], kv[V_TGT + 5]
    kv[V_REF + 6] = kv[V_TGT + 6]
    if vx == 0.0 and vy == 0.0 and vz == 0.0:
        kv[V_REF], kv[V_REF + 1], kv[V_REF + 2] = px, py, pz
        kv[V_REF + 3], kv[V_REF + 4], kv[V_REF + 5] = vx, vy, vz
        return
    dt = t - kv[V_TGT_T0]
    z = pz + vz * dt
    if z < kv[V_FLOOR] and vz < 0.0:
        z, vz = kv[V_FLOOR], 0.0
    kv[V_REF], kv[V_REF + 1], kv[V_REF + 2] = px + vx * dt, py + vy * dt, z
    kv[V_REF + 3], kv[V_REF + 4], kv[V_REF + 5] = vx, vy, vz


_N_WARM_ROTORS = 4


def load_kernel() -> None:
    """Compile :func:`advance_ticks` (or load it from numba's cache) with the argument types the
    Simulator passes, one tick of a grounded, disarmed vehicle."""
    n = _N_WARM_ROTORS
    ki = np.zeros(N_KI, dtype=np.int64)
    ki[K_CTRL_EVERY] = 1
    ki[K_HZ] = 1
    ki[K_GND] = 1
    kv = np.zeros(state_offsets(ki, n))
    cfg = config_buffer(ki, (np.ones(N_CONST), np.zeros((COLS_ROWS, n)), np.ones(N_GAINS),
                             np.ones((n, N_CHANNELS)), np.ones(n), np.zeros((N_CHANNELS, n)), np.zeros(1),
                             np.zeros((1, TRAJ_AXES)), np.zeros(1)))
    advance_ticks(1, ki, kv, cfg, np.zeros((0, NF)), np.zeros(0), np.zeros(0), np.zeros((1, row_width(n))), 1,
                  False, np.zeros((8, EVENT_FIELDS)))


__all__ = [
    "ADVANCE_TICKS_ARGS", "ADVANCE_TICKS_RETURNS", "EVENT_FIELDS", "EV_CRASH", "EV_FAULT_END",
    "EV_FAULT_START",
    "EV_LIFTOFF", "EV_TOUCHDOWN",
    "N_KI", "N_KV", "X_ACTUATOR_BLOCK", "X_CRASHED", "X_DONE", "X_EVENTS_FULL", "X_SENSOR_BLOCK",
    "advance_ticks", "config_buffer", "fault_truth_into", "faulted_plant_tick", "kernel_arrays",
    "load_kernel", "row_width", "state_offsets", "state_views",
]
