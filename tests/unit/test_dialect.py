"""The committed dialect module is exactly what mavgen makes of the committed XML."""

from pathlib import Path

import pytest

from companion.mavlink.dialect import generate, mavftc


def test_generated_module_matches_xml(tmp_path: Path) -> None:
    out = tmp_path / "mavftc.py"
    generate.generate(out)
    assert out.read_text() == generate.MODULE.read_text(), (
        "companion/mavlink/dialect/mavftc.py is stale: run `python -m companion.mavlink.dialect.generate`"
    )


@pytest.mark.parametrize("msgid", [52000, 52001, 52002, 52003])
def test_ids_outside_reserved_ranges(msgid: int) -> None:
    assert msgid in mavftc.mavlink_map
    assert not (0 <= msgid <= 255 or 300 <= msgid <= 10000 or 11000 <= msgid <= 11999)


def test_round_trip_compensation() -> None:
    mav = mavftc.MAVLink(None, 1, 191)
    msg = mavftc.MAVLink_ftc_compensation_message(
        1234, 1, 1, mavftc.MAVFTC_STRATEGY_AFTC, [1.5, 0.0, 0.0, -0.01], 4, [1.0, 0.75, 1.0, 1.0, 0, 0, 0, 0]
    )
    buf = msg.pack(mav)
    assert buf[0] == 0xFD  # MAVLink 2 magic
    back = mav.parse_char(buf)
    assert back is not None and back.get_type() == "FTC_COMPENSATION"
    assert back.u_offset[0] == pytest.approx(1.5)
    assert back.rotor_effectiveness[1] == pytest.approx(0.75)
