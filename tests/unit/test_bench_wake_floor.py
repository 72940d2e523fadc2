"""The wake floor benchmark measures real processes and stops them (tools/bench_wake_floor.py)."""

from __future__ import annotations

import pytest

from tools import bench_wake_floor


def test_floor_processes_pass_every_datagram_and_report_a_share() -> None:
    figures = bench_wake_floor.measure(rate_hz=100.0, size=64, warmup_s=0.3, window_s=1.0)
    assert figures["sent"] > 0
    assert figures["received"] == figures["sent"]
    for role in bench_wake_floor.ROLES:
        assert 0.0 <= figures[role] < 1.0


@pytest.mark.parametrize(("argv", "named"), [(["--rate-hz", "0"], "--rate-hz"),
                                             (["--datagram-bytes", "70000"], "--datagram-bytes")])
def test_bad_arguments_are_named(argv: list[str], named: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as stop:
        bench_wake_floor.main(argv)
    assert stop.value.code == 2
    assert named in capsys.readouterr().err
