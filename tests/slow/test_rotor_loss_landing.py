"""The rotor-loss landing from a 10 m hover, the issue's scenario with sensor noise (a few seeds;
the ten-seed tables are `python -m tools.rotor_loss`, docs/rotor_loss.md §7)."""

from __future__ import annotations

import pytest

from tools.rotor_loss import measure, scenario


@pytest.mark.slow
@pytest.mark.parametrize(("rotor", "seed"), [(1, 1), (2, 2), (3, 3), (4, 4)])
def test_lands_when_the_command_comes_at_the_onset(rotor: int, seed: int) -> None:
    out, _ = measure(scenario("pelican", rotor, 10.0, 0.0, seed, rectangle=False))
    assert out.landed and out.disarmed and not out.crashed
    assert out.touchdown_speed_m_s <= 1.0
    assert out.stabilised_after_s < 8.0 and out.drift_m < 3.0


@pytest.mark.slow
def test_lands_during_the_rectangle() -> None:
    out, _ = measure(scenario("pelican", 1, 10.0, 0.0, 1, rectangle=True))
    assert out.landed and out.disarmed and out.touchdown_speed_m_s <= 1.0


@pytest.mark.slow
def test_the_companions_0_3_s_isolation_is_too_late_at_10_m() -> None:
    """The measured limit the docs state: the cascade's 0.3 s on three rotors leaves the Pelican
    too tilted and sinking too fast for its thrust margin (docs/rotor_loss.md §7)."""
    out, _ = measure(scenario("pelican", 1, 10.0, 0.3, 1, rectangle=False))
    assert out.crashed and out.touchdown_speed_m_s > 5.0
