"""The SITL's truth payload (companion.telemetry.schema.encode_truth) byte for byte: each number
as ``_num`` writes it, also where the text of a tuple is kept from the sample before."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from companion.telemetry import schema


def _each(values: Any) -> str:
    """The array as one ``_num`` after another (the encoder's rule, number by number)."""
    return "[" + ",".join(schema._num(v) for v in values) + "]"


def _reference(prefix: str, t_boot_ms: int, arrays: tuple[Any, ...], vel: Any) -> bytes:
    u, off, eff, pos, eul = arrays
    v = "null" if vel is None else _each(vel)
    return (f'{prefix}{t_boot_ms},"u_fault":{_each(u)},"rotor_omega_sq_offset":{_each(off)},'
            f'"rotor_effectiveness":{_each(eff)},"pos_m":{_each(pos)},"euler_rad":{_each(eul)},'
            f'"vel_m_s":{v}}}').encode()


def test_truth_payload_bytes_are_each_number_as_num_writes_it() -> None:
    prefix = schema.truth_prefix("v1")
    healthy = ((0.0, 0.0, 0.0, 0.0), (0.0,) * 4, (1.0,) * 4)
    negative_zero = ((-0.0, 0.0, 0.0, 0.0), (0.0,) * 4, (1.0,) * 4)  # equal to healthy, not its text
    odd = ((0.5, math.nan, 0, -1e-9), [100.0, -math.inf], (np.float64(0.9), True))
    rng = np.random.default_rng(3)
    samples = [healthy, healthy, negative_zero, healthy, odd, odd, healthy]
    for k, fault in enumerate(samples):
        pos, eul, vel = (tuple(rng.normal(0.0, 10.0 ** rng.integers(-8, 8), 3).tolist()) for _ in range(3))
        for v in (vel, None):
            arrays = (*fault, pos, eul)
            assert schema.encode_truth(prefix, k, *arrays, v) == _reference(prefix, k, arrays, v)
    # the kept text is that of the very tuple: the one written before, then a fresh equal one
    assert schema.encode_truth(prefix, 0, *healthy, (0.0,), (0.0,)) == schema.encode_truth(
        prefix, 0, *(tuple(a) for a in healthy), (0.0,), (0.0,))
