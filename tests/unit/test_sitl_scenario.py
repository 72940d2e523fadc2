"""Scenario files: shipped ones load; bad ones fail before running, naming the field."""

from __future__ import annotations

from pathlib import Path

import pytest

from companion.model.config import ConfigError
from sitl.scenario import list_scenarios, load_scenario

GOOD = """
name = "t"
duration_s = 5.0
[vehicle]
profile = "pelican"
[rates]
physics_hz = 1000
control_hz = 500
"""


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "s.toml"
    p.write_text(text)
    return p


@pytest.mark.parametrize("name", list_scenarios())
def test_shipped_scenarios_load(name: str) -> None:
    sc = load_scenario(name)
    assert sc.name == name


def test_good_file(tmp_path: Path) -> None:
    assert load_scenario(write(tmp_path, GOOD)).rates.control_hz == 500


@pytest.mark.parametrize(
    "extra,field",
    [
        ("bogus = 1\n", "bogus"),
        ("seed = \"one\"\n", "seed"),
        ("[control]\naltitude_wn_rad_s = -1.0\n", "control.altitude_wn_rad_s"),
        ("[noise]\npos_power = [0.0, 0.0, -1.0]\n", "noise.pos_power[2]"),
        ("[[faults]]\ntarget = \"rotor\"\nrotor = 5\nkind = \"total_loss\"\n", "faults[0].rotor"),
        ("[[faults]]\ntarget = \"rotor\"\nrotor = 1\nkind = \"melt\"\n", "faults[0].kind"),
        ("[[faults]]\ntarget = \"thrust\"\nkind = \"stuck\"\n", "faults[0].kind"),
    ],
)
def test_bad_field_named(tmp_path: Path, extra: str, field: str) -> None:
    text = GOOD.replace('name = "t"\n', 'name = "t"\n' + extra) if not extra.startswith("[") else GOOD + extra
    with pytest.raises(ConfigError) as ei:
        load_scenario(write(tmp_path, text))
    assert ei.value.field == field, str(ei.value)


def test_negative_mass(tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as ei:
        text = GOOD.replace('profile = "pelican"', 'profile = "pelican"\nmass_kg = -1.0')
        load_scenario(write(tmp_path, text))
    assert ei.value.field == "vehicle.mass_kg"


def test_rates_must_divide(tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as ei:
        load_scenario(write(tmp_path, GOOD.replace("control_hz = 500", "control_hz = 300")))
    assert ei.value.field == "rates.control_hz"


def test_unknown_profile(tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as ei:
        load_scenario(write(tmp_path, GOOD.replace('"pelican"', '"nope"')))
    assert ei.value.field == "vehicle.profile"
