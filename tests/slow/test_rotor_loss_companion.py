"""The companion in process with the offline SITL (tools.rotor_loss_companion): a stopped rotor is
rated ROTOR_LOST from the ESC speeds within the survivable isolation time and the landing it
commands lands; no shipped scenario (fault-free, takeoff and landing, the paper's partial
faults, the fatal one) is rated ROTOR_LOST."""

from __future__ import annotations

import pytest

from sitl.offline import run
from sitl.scenario import load_scenario
from tools.rotor_loss_companion import InProcessCompanion, fly

pytestmark = pytest.mark.slow

#: the longest isolation from 10 m that the Pelican survives (docs/rotor_loss.md §7) [ms]
SURVIVABLE_ISOLATION_MS = 56.0


def test_a_stopped_rotor_is_rated_from_the_esc_speeds_and_lands() -> None:
    out = fly(rotor=2, seed=3, with_esc=True)
    assert out.source == "esc speed" and out.commanded_rotor == 2
    assert out.isolation_ms <= SURVIVABLE_ISOLATION_MS
    assert out.landed and out.disarmed and not out.crashed and out.touchdown_speed_m_s <= 1.0


@pytest.mark.parametrize("name", ["takeoff_land", "scenario2_rotor2", "rectangle_fatal"])
def test_no_shipped_scenario_is_rated_rotor_lost(name: str) -> None:
    sc = load_scenario(name)
    comp = InProcessCompanion(sc, with_esc=True)
    run(sc, on_output=comp, stop_on_crash=True)
    assert comp.core.rotor_loss.lost_rotor == 0 and comp.commanded_rotor == 0
