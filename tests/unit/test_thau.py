"""The observers' law (companion.model.thau): the channels' matrices are the paper's equations,
and the compiled per-sample kernel equals the plain-float reference written like §3."""

from __future__ import annotations

import random
from typing import Any

import numpy as np
import pytest
from test_observers import every_path_run

from companion.model import thau
from companion.model.vehicle import load_profile
from companion.observers import (
    OUT_CHANNEL_BLOCKS,
    DetectionConfig,
    ObserverBank,
    ObserverConfig,
    detection_gains,
    estimator_channel,
    estimator_gains,
    kernel_channels,
    kernel_params,
    two_state_channel,
)

PROFILE = load_profile("pelican")


def _linear(a: np.ndarray, b: np.ndarray, x: tuple[float, ...], w: tuple[float, ...]) -> np.ndarray:
    return np.asarray(a @ np.array(x) + b @ np.array(w))


@pytest.mark.parametrize("cfg", [ObserverConfig(), ObserverConfig(form="paper"),
                                 ObserverConfig(sigma_gamma_per_s=0.1)])
def test_channel_matrices_are_equations_12_16_and_20(cfg: ObserverConfig) -> None:
    rng = random.Random(3)
    inertia = (PROFILE.mass_kg,) + tuple(PROFILE.inertia_kg_m2)
    for i, g in enumerate(estimator_gains(PROFILE, cfg)):
        ch = estimator_channel(g, inertia[i])
        for _ in range(5):
            x = tuple(rng.uniform(-2, 2) for _ in range(thau.ATO_STATES))
            w = tuple(rng.uniform(-2, 2) for _ in range(thau.N_INPUTS))
            rhs = thau.ato_rhs(x, w, g.k1_per_s, g.k2_per_s2, g.gamma_g, g.sigma_gamma_per_s, inertia[i])
            assert np.allclose(_linear(ch.a, ch.b, x, w), rhs, rtol=1e-13, atol=1e-13)
    for k1, k2 in detection_gains(DetectionConfig()):
        ch = two_state_channel(k1, k2)
        x2 = (rng.uniform(-2, 2), rng.uniform(-2, 2))
        w = tuple(rng.uniform(-2, 2) for _ in range(thau.N_INPUTS))
        assert np.allclose(_linear(ch.a, ch.b, x2, w), thau.thau_rhs(x2, w, k1, k2), rtol=1e-13, atol=1e-13)


def test_layout_follows_from_the_channel_sizes() -> None:
    channels = kernel_channels(PROFILE)
    sizes = [len(ch.flat(0.01)) for ch in channels]
    assert sizes == [thau.channel_size(thau.DET_STATES)] + [thau.channel_size(thau.ATO_STATES)] * 4 \
        + [thau.channel_size(thau.DET_STATES)] * 4
    starts = np.cumsum([0] + sizes)
    assert (thau.C_PERP, thau.C_THRUST, thau.C_ROT, thau.C_DET, thau.C_SIZE) == (
        starts[0], starts[1], starts[2], starts[5], starts[9])
    assert len(kernel_params(PROFILE)) == thau.params_size(PROFILE.n_rotors)
    # ObserverBank.step unpacks the per-channel outputs in one statement: 4-wide blocks from 0
    assert OUT_CHANNEL_BLOCKS == tuple(range(0, 4 * len(OUT_CHANNEL_BLOCKS), 4))
    assert thau.O_ROTORS == 4 * len(OUT_CHANNEL_BLOCKS)
    # f̂ sits where the estimator's channels keep it
    assert thau.F_HAT[1:] == tuple(thau.S_ROT + thau.ATO_STATES * i + thau.ROT_F for i in range(3))


@pytest.mark.parametrize("cfg", [
    ObserverConfig(), ObserverConfig(motor_lag_on="omega_sq", command_hold="zoh", gyroscopic=False)])
def test_kernel_equals_the_reference(cfg: ObserverConfig) -> None:
    # Every kernel call of a bank over a run that takes every path (warm-up, detection, a freeze,
    # a gap, jittery intervals, a landing with ground contact) is repeated by the reference.
    bank = ObserverBank(PROFILE, cfg)
    n = PROFILE.n_rotors

    def matrices(dt_s: float) -> list[Any]:
        return [ch.matrices(dt_s) for ch in bank._channels]

    ref = thau.ThauReference(kernel_params(PROFILE, cfg), n, matrices)
    kernel = bank._kernel
    worst = {"f_hat": 0.0, "residual": 0.0, "u": 0.0, "omega_sq": 0.0}
    actions: set[int] = set()

    def spy(st: Any, pa: Any, co: Any, inp: Any, out: Any) -> None:
        # f̂ is also set between samples (the contact rollback): start the reference from it
        ref.f_hat = tuple(float(st[i]) for i in thau.F_HAT)
        kernel(st, pa, co, inp, out)
        v = [float(x) for x in inp]
        assert len(v) == thau.inp_size(n)
        fresh, action, keep = int(v[thau.I_FRESH]), int(v[thau.I_ACTION]), int(v[thau.I_KEEP])
        dt_s, at_rest = v[thau.I_DT], int(v[thau.I_AT_REST])
        meas, cmd = v[thau.I_POS:thau.I_CMD], v[thau.I_CMD:]
        f, res, u, w2 = ref.step(list(cmd), fresh, action, keep, dt_s, at_rest, meas[0:3], meas[3:6],
                                 meas[6:9], meas[9:12])
        actions.add(action)
        o = list(out)
        for key, mine, theirs in (("f_hat", o[thau.O_F:thau.O_F + 4], f),
                                  ("residual", o[thau.O_R:thau.O_R + 4], res),
                                  ("u", o[thau.O_U:thau.O_U + 4], u),
                                  ("omega_sq", o[thau.O_ROTORS + 2 * n:thau.O_ROTORS + 3 * n], w2)):
            for a, b in zip(mine, theirs, strict=True):
                worst[key] = max(worst[key], abs(a - b) / max(1.0, abs(b)))

    bank._kernel = spy
    steps = 0
    for s, freeze, landing in every_path_run():
        bank.step(s, freeze, landing)
        steps += 1
    assert actions == {thau.A_FROZEN, thau.A_INIT, thau.A_RESTART, thau.A_RUN}
    assert steps > 1000
    # the reference sums in the paper's order (tan θ, Φx + G0 w₀ + G1 w₁ with the zero inputs):
    # last-bit differences only
    assert max(worst.values()) <= 1e-9, worst


def test_python_version_is_the_interpreted_kernel() -> None:
    plain = thau.python_version(thau.ato_step)
    compiled_source = getattr(thau.ato_step, "py_func", thau.ato_step)
    assert not hasattr(plain, "py_func") and plain.__code__ is compiled_source.__code__
    assert plain.__globals__["_estimator"].__code__.co_name == "_estimator"
    assert not hasattr(plain.__globals__["_estimator"], "py_func")
