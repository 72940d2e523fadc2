"""A small tolerance sweep end to end: its bounds are physically consistent and load as a bounds file.

Consistency: for sustained (constant) thrust faults NA <= PFTA <= AFTA <= min(m g, T_max - m g)
= 9.81 N for the pelican; the written TOML loads through ``companion.bounds.load_bounds``.
"""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from companion.bounds import load_bounds
from companion.model.vehicle import load_profile
from tools.sweep import main


@pytest.mark.slow
def test_small_sweep_end_to_end(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "sweep"
    rc = main(["--magnitudes", "0", "2", "4", "7", "9", "10.5", "--faults", "const_loss", "sine_0.2hz",
               "--seeds", "1", "--duration-s", "120", "--fault-start-s", "40", "--out", str(out),
               "--no-progress"])
    assert rc == 0
    md = (out / "bounds.md").read_text()
    assert "Criterion: tolerated = no crash" in md and "wall time" in md and "±10 N" in md
    rows = list(csv.DictReader((out / "results.csv").open()))
    assert len(rows) == 6 * 2 * 3
    profile = load_profile("pelican")
    cap = profile.max_tolerable_thrust_fault_n
    assert cap == pytest.approx(9.81)

    def bound(fault: str, ctl: str) -> float:
        b = 0.0
        for mag in sorted({float(r["magnitude_n"]) for r in rows}):
            if not all(r["tolerated"] == "True" for r in rows
                       if r["fault"] == fault and r["controller"] == ctl and float(r["magnitude_n"]) == mag):
                break
            b = mag
        return b

    na, pf, af = (bound("const_loss", c) for c in ("normal", "pftc", "aftc"))
    assert 0.0 < na <= pf <= af <= cap
    # 10.5 N sustained is beyond what the rotors can cancel: nobody tolerates it
    assert all(r["tolerated"] == "False" for r in rows if r["fault"] == "const_loss"
               and float(r["magnitude_n"]) == 10.5)
    settings = load_bounds(out / "pelican_sweep.toml", profile)
    t = settings.severity.thrust_n
    assert 0.0 < t.na <= t.pfta <= t.afta <= cap
    assert "sweep:" in capsys.readouterr().err
