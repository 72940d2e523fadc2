"""The compiled frame (sitl.frame_kernel) gives pymavlink's packets of the telemetry builder's messages.

Each case is one frame sample (measurement, commanded and effective ω² of each rotor, stamp) on a
stand-in simulator whose public members are the Simulator's own code; the reference is pymavlink's
``msg.pack`` of the message :class:`sitl.telemetry.TelemetryBuilder` builds from it, with the
sequence number each packet gets. Values at and past the fields' limits, NaN, infinities, rotor
counts beyond each message's channels, sequence numbers that wrap; where pymavlink (or the
builder) refuses a value, the kernel refuses the frame.
"""

from __future__ import annotations

import math
import random
import struct
from typing import Any

import numpy as np
import pytest

from companion.mavlink.dialect import mavftc as C
from companion.model.jit import JIT_ACTIVE
from companion.model.vehicle import load_profile
from sitl.commands import Home
from sitl.frame_kernel import FRAME_IDS, FRAME_MESSAGES, FramePacker, load_kernel
from sitl.sim import FaultTruth, Simulator
from sitl.telemetry import TelemetryBuilder

#: random frames per profile
N_FRAMES = 400
#: values a float field or a sample may take besides random ones
_SPECIAL = (0.0, -0.0, math.pi, -math.pi, 3 * math.pi, -7.5 * math.pi, 1e-45, 3.4028234e38, 3.5e38,
            -3.5e38, 1e300, float("nan"), -float("nan"), float("inf"), float("-inf"))
#: the refusals of pymavlink's pack and of the builder's conversions
REFUSALS = (struct.error, ValueError, OverflowError)


class SampleSim:
    """The members the telemetry builder and the frame packer read, computed by the Simulator's own
    code (its properties, unbound) from a sample set here."""

    measurement = Simulator.measurement
    measurement_vector = Simulator.measurement_vector
    rotor_pwm_us = Simulator.rotor_pwm_us
    state = Simulator.state
    state_vector = Simulator.state_vector
    #: the sample is set in the Python attributes, never left in the compiled ticks' vectors
    _in_vectors = False

    def __init__(self, profile: Any, n_rotors: int) -> None:
        self.profile = profile
        self.n_rotors = n_rotors
        self.tick = 0
        self._y: tuple[float, ...] = (0.0,) * 12
        self._y_time_s = 0.0
        self.rotor_cmd_omega_sq: tuple[float, ...] = (0.0,) * n_rotors
        self.rotor_omega_sq_effective: tuple[float, ...] = (0.0,) * n_rotors
        self._s = np.zeros(12)
        self._omega = np.zeros(n_rotors)
        self.fault_truth = FaultTruth((0.0,) * 4, (0.0,) * n_rotors, (1.0,) * n_rotors)
        self.crashed = False

    def truth(self) -> FaultTruth:
        return self.fault_truth


def _float(rng: random.Random, scale: float) -> float:
    r = rng.random()
    if r < 0.15:
        return rng.choice(_SPECIAL)
    if r < 0.25:
        return struct.unpack("<d", struct.pack("<Q", rng.getrandbits(64)))[0]
    if r < 0.3:  # about the integer fields' limits (GLOBAL_POSITION_INT's cm/s, mm, 1e-7 deg)
        return rng.choice((1.0, -1.0)) * rng.choice((327.67, 327.675, 327.68, 327.685, 1e3, 2.1e6, 2.2e7))
    return rng.uniform(-scale, scale)


def _omega_sq(rng: random.Random, w2_max: float, extremes: bool) -> float:
    r = rng.random()
    if extremes and r < 0.1:
        return rng.choice(_SPECIAL)
    if r < 0.2:
        return rng.choice((0.0, w2_max, 1.0000001 * w2_max, -1.0))
    return rng.uniform(0.0, w2_max)


def _sample(sim: SampleSim, rng: random.Random, extremes: bool) -> int:
    """A random sample into ``sim``; returns its stamp [µs]."""
    w2_max = sim.profile.omega_sq_max_rad2_s2
    if extremes:
        sim._y = tuple(_float(rng, 1e4) for _ in range(12))
    else:
        sim._y = tuple(rng.uniform(-50.0, 50.0) for _ in range(12))
    n = sim.n_rotors
    sim.rotor_cmd_omega_sq = tuple(_omega_sq(rng, w2_max, extremes) for _ in range(n))
    sim.rotor_omega_sq_effective = tuple(_omega_sq(rng, w2_max, extremes) for _ in range(n))
    value = (lambda: _float(rng, 1e4)) if extremes else (lambda: rng.uniform(-50.0, 50.0))
    sim._s = np.array([value() for _ in range(12)])
    sim.fault_truth = FaultTruth((value(), value(), value(), value()), tuple(value() for _ in range(n)),
                                 tuple(value() for _ in range(n)))
    sim.crashed = rng.random() < 0.3
    sim.tick += 1
    r = rng.random()
    if extremes and r < 0.05:
        return int(rng.choice((2**32 * 1000, 2**32 * 1000 - 1, 2**63 - 1)))
    return rng.randint(0, 2**40) if r < 0.5 else rng.randint(0, 10**9)


def _reference(tb: TelemetryBuilder, indices: list[int], seq: int, sysid: int, compid: int) -> bytes | None:
    """pymavlink's packets of the builder's messages, one sequence number after another (None:
    the builder or pymavlink refuses one)."""
    mav = C.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    out = []
    try:
        for j, fm in enumerate(indices):
            mav.seq = (seq + j) % 256
            msg = tb.build(FRAME_IDS[fm])
            assert msg is not None
            out.append(bytes(msg.pack(mav)))
    except REFUSALS:
        return None
    return b"".join(out)


@pytest.fixture(scope="module", autouse=True)
def _kernel() -> None:
    if not JIT_ACTIVE:
        pytest.skip("the compiled frame is used only where numba compiles it")
    load_kernel()


@pytest.mark.parametrize("profile", ["pelican", "ardupilot_quad"])
@pytest.mark.parametrize("n_rotors", [1, 4, 6, 17, 33])
@pytest.mark.parametrize("extremes", [False, True], ids=["plain", "extremes"])
def test_frames_equal_pymavlinks_packets(profile: str, n_rotors: int, extremes: bool) -> None:
    rng = random.Random(f"{profile}{n_rotors}{extremes}")
    sim = SampleSim(load_profile(profile), n_rotors)
    home = Home(rng.uniform(-89.0, 89.0), rng.uniform(-180.0, 180.0), rng.uniform(-400.0, 9000.0))
    tb = TelemetryBuilder(sim, None, home, None)  # type: ignore[arg-type]
    fp = FramePacker(sim, home)
    packed = refused = truncated = 0
    packed_messages: set[int] = set()
    for _ in range(N_FRAMES // (4 if extremes else 8)):
        stamp = _sample(sim, rng, extremes)
        tb.begin_frame(stamp)
        fp.sample(sim, stamp)
        fp.sample_truth(sim)
        indices = rng.sample(range(len(FRAME_MESSAGES)), rng.randint(1, len(FRAME_MESSAGES)))
        seq = rng.choice((255, 254, 253, 0, rng.randint(0, 255)))
        sysid, compid = rng.randint(1, 255), rng.randint(0, 255)
        want = _reference(tb, indices, seq, sysid, compid)
        got = fp.pack(indices, seq, sysid, compid)
        assert got == want
        if got is None:
            refused += 1
            continue
        packed += 1
        ends = fp.ends(len(indices))
        assert ends[-1] == len(got)
        starts = [0, *ends[:-1]]
        for j, a in enumerate(starts):
            assert got[a + 4] == (seq + j) % 256  # the sequence numbers wrap
            truncated += got[a + 1] < FRAME_MESSAGES[indices[j]].unpacker.size
        packed_messages.update(indices)
    assert packed > 0 and truncated > 0
    assert packed_messages == set(range(len(FRAME_MESSAGES)))
    if extremes:
        assert refused > 0  # the refusals were exercised, and agreed


def test_the_frame_of_a_flying_simulator_is_the_builders() -> None:
    from sitl.scenario import InitialState, Scenario

    for name in ("pelican", "ardupilot_quad"):
        sc = Scenario(vehicle=load_profile(name), name="frame",
                      initial=InitialState(pos_m=(0.0, 0.0, 10.0), vel_m_s=(1.0, -2.0, 0.5),
                                           euler_rad=(0.1, -0.2, 3.1), armed=True, hover_rotors=True))
        sim = Simulator(sc)
        tb = TelemetryBuilder(sim, None, Home(), None)  # type: ignore[arg-type]
        fp = FramePacker(sim, Home())
        everything = list(range(len(FRAME_MESSAGES)))
        for k in range(300):
            sim.step()
            stamp = sim.time_usec
            tb.begin_frame(stamp)
            fp.sample(sim, stamp)
            fp.sample_truth(sim)
            assert fp.pack(everything, k % 256, 1, 1) == _reference(tb, everything, k % 256, 1, 1)
        assert np.all(np.isfinite(fp.inp))
