"""sitl.params: validation, refusal semantics, protocol answers (no simulator needed)."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.mavlink.dialect import mavftc
from sitl.params import INT32, ParamError, ParamSpec, ParamTable, autopilot_params, decode_param_id


def table() -> ParamTable:
    return autopilot_params(4, 500.0, {mavftc.MAVLINK_MSG_ID_ATTITUDE: 100.0})


def test_defaults_and_read_by_name_and_index() -> None:
    t = table()
    assert t.get("LAND_SPEED") == 0.5
    assert t.get_int("SYS_FAILURE_EN") == 0
    assert t.get("SR_ATTITUDE") == 100.0
    v = t.read("LAND_SPEED\x00\x00", -1)
    assert (v.param_id, v.value, v.index, v.count) == ("LAND_SPEED", 0.5, 0, len(t))
    second = list(t)[1].name
    assert t.read("", 1).param_id == second and t.read("", 1).index == 1


@pytest.mark.parametrize("value", [99.0, -1.0, math.nan, math.inf, -math.inf])
def test_refused_set_answers_unchanged_value_with_reason(value: float) -> None:
    t = table()
    v, why = t.handle_set("LAND_SPEED", value)
    assert v.value == 0.5 and why is not None and "LAND_SPEED" in why
    assert t.get("LAND_SPEED") == 0.5


def test_integer_params_refuse_fractions_and_mask_range() -> None:
    t = table()
    assert t.handle_set("SYS_FAILURE_EN", 0.5)[1] is not None
    assert t.handle_set("SIM_ENGINE_FAIL", 16)[1] is not None  # 4 rotors: bits 0..3
    v, why = t.handle_set("SIM_ENGINE_FAIL", 15)
    assert why is None and v.value == 15.0 and v.param_type == INT32


def test_hook_refusal_rolls_back() -> None:
    t = table()

    def refuse(name: str, value: float) -> None:
        raise ParamError(f"{name}: no")

    t.on_set("TKOFF_SPEED", refuse)
    v, why = t.handle_set("TKOFF_SPEED", 2.0)
    assert why == "TKOFF_SPEED: no" and v.value == 1.5


def test_unknown_name_raises() -> None:
    with pytest.raises(ParamError):
        table().handle_set("NO_SUCH_PARAM", 1.0)


def test_spec_checks_its_own_definition() -> None:
    with pytest.raises(ParamError):
        ParamSpec("A_NAME_THAT_IS_TOO_LONG", 0, 0, 1)
    with pytest.raises(ParamError):
        ParamSpec("X", 5, 0, 1)


def test_param_id_decoding() -> None:
    assert decode_param_id(b"LAND_SPEED\x00\x00\x00\x00\x00\x00") == "LAND_SPEED"
    assert decode_param_id("SIM_ENGINE_FAIL_") == "SIM_ENGINE_FAIL_"  # 16 chars, no NUL


@given(st.floats(allow_nan=True, allow_infinity=True))
def test_any_float_is_stored_in_range_or_refused(x: float) -> None:
    t = table()
    v, why = t.handle_set("SIM_ENGINE_MUL", x)
    if why is None:
        assert 0.0 <= v.value <= 1.0 and v.value == x
    else:
        assert v.value == 1.0
