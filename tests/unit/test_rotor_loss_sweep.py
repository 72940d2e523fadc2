"""``python -m tools.sweep rotor-loss``: the grid's flights and the map they give."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from sitl.batch import VehicleSetup, run_batch
from tools.sweep import main as sweep_main
from tools.sweep_rotor_loss import base_scenario, lost_rotor, onset_s


@pytest.mark.parametrize("speed_m_s", [0.0, 0.25, 2.0])
def test_the_rotor_stops_while_flying_at_the_speed(speed_m_s: float) -> None:
    sc = base_scenario("pelican", 10.0, speed_m_s, 0.03).replace(duration_s=onset_s())
    res = run_batch(sc, [VehicleSetup("normal", (lost_rotor(1),), 1, 1, 0.03)])
    vx, vy, vz = res.final_state[0, 3:6]
    assert abs(vx - speed_m_s) < 0.05 * max(speed_m_s, 1.0) and abs(vy) < 0.05 and abs(vz) < 0.05
    assert res.final_state[0, 2] == pytest.approx(10.0, abs=0.1)


def test_map_marks_the_late_command_unsurvivable(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """From 10 m the companion's 30 ms lands (docs/rotor_loss.md §7: up to 56 ms), 200 ms crashes."""
    assert sweep_main(["rotor-loss", "--heights", "10", "--speeds", "0", "--isolation-ms", "30", "200",
                       "--rotors", "2", "--seeds", "1", "--out", str(tmp_path), "--no-progress"]) == 0
    rows = list(csv.DictReader((tmp_path / "results.csv").open()))
    by_ms = {float(r["isolation_ms"]): r for r in rows}
    assert set(by_ms) == {30.0, 200.0}
    assert by_ms[30.0]["survived"] == "True" and float(by_ms[30.0]["touchdown_speed_m_s"]) <= 1.0
    assert by_ms[200.0]["survived"] == "False" and by_ms[200.0]["crashed"] == "True"
    assert np.isfinite(float(by_ms[30.0]["spin_stable_after_s"]))
    md = (tmp_path / "map.md").read_text()
    assert "**Isolation delay 30 ms**" in md and "| 10 | ✓ 0.5" in md and "| 10 | ✗ all" in md
    assert md in capsys.readouterr().out
