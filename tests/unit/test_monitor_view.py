"""The monitor's live table: one row per vehicle, worst severity first, truth beside the estimate.

Rendered with rich to a fixed-width console without a terminal, the way the monitor draws it.
"""

from __future__ import annotations

from rich.console import Console

from companion.telemetry import schema
from tools.monitor import SEVERITY_STYLE, VehicleRow, by_severity, live_table, truth_on_channel

NOW_S = 1000.0
FLEET = 20
#: wide enough for every column of the table
WIDTH = 160


def _row(name: str, level: str | None, f_hat: list[float] | None = None, truth: list[float] | None = None,
         link: str = "connected", age_s: float = 0.1) -> VehicleRow:
    r = VehicleRow(name)
    wall = NOW_S - age_s
    if f_hat is not None:
        r.apply(schema.ESTIMATE, {"t_boot_ms": 1000, "f_hat": f_hat, "residual_norm": 0.0}, wall)
    if level is not None:
        r.apply(schema.SEVERITY, {"level": level, "channel": 0, "strategy": "pftc"}, wall)
    if truth is not None:
        r.apply(schema.TRUTH, {"u_fault": truth}, wall)
    r.apply(schema.STATUS, {"link": {"state": link}}, wall)
    return r


def _render(rows: dict[str, VehicleRow]) -> str:
    console = Console(width=WIDTH, record=True, force_terminal=False, color_system=None)
    console.print(live_table(rows, NOW_S))
    return console.export_text()


def test_worst_first_then_lost_then_stale_then_name() -> None:
    rows = {r.vehicle: r for r in (
        _row("v3", "NA"), _row("v1", "PFTA"), _row("v2", "PARKING"), _row("v4", "AFTA"),
        _row("v5", "NA", link="lost"), _row("v6", "NA", age_s=10.0), _row("v7", None),
        _row("v8", "ROTOR_LOST"),
    )}
    order = [r.vehicle for r in by_severity(rows, NOW_S)]
    assert order == ["v8", "v2", "v4", "v1", "v5", "v6", "v3", "v7"]


def test_truth_on_the_channel_of_the_largest_estimate() -> None:
    r = _row("v1", "PFTA", f_hat=[-4.4, 0.01, 0.0, 0.0], truth=[-4.5, 0.0, 0.0, 0.0])
    assert truth_on_channel(r) == "4.5 N U_T"
    r = _row("v2", "NA", f_hat=[0.0, 0.0, 0.2, 0.0], truth=[0.0, 0.0, 0.25, 0.0])
    assert truth_on_channel(r) == "0.25 N m U_theta"
    assert truth_on_channel(_row("v3", "NA", f_hat=[1.0, 0.0, 0.0, 0.0])) == "-"  # no truth published


def test_twenty_vehicles_one_row_each_in_severity_order() -> None:
    levels = ("NA", "PFTA", "AFTA", "PARKING")
    rows = {}
    for k in range(1, FLEET + 1):
        r = _row(f"v{k}", levels[k % len(levels)], f_hat=[float(k), 0.0, 0.0, 0.0],
                 truth=[float(k) + 0.5, 0.0, 0.0, 0.0])
        rows[r.vehicle] = r
    text = _render(rows)
    lines = text.splitlines()
    assert f"{FLEET} vehicles" in lines[0]
    body = [[c.strip() for c in ln.split("│")[1:-1]] for ln in lines if ln.startswith("│")]
    assert sorted(c[0] for c in body) == sorted(f"v{k}" for k in range(1, FLEET + 1))
    ranks = [levels.index(c[1]) for c in body]
    assert ranks == sorted(ranks, reverse=True)
    # within a level, by number: v3 before v7 before v11
    parking = [c[0] for c in body if c[1] == "PARKING"]
    assert parking == ["v3", "v7", "v11", "v15", "v19"]
    # the estimate and the truth of one vehicle sit in one row
    v7 = next(c for c in body if c[0] == "v7")
    assert "7 N U_T" in v7 and "7.5 N U_T" in v7


def test_rows_coloured_by_severity() -> None:
    rows = {"v1": _row("v1", "PARKING"), "v2": _row("v2", "NA")}
    console = Console(width=WIDTH, record=True, force_terminal=True, color_system="standard")
    console.print(live_table(rows, NOW_S))
    lines = console.export_text(styles=True).splitlines()
    parking = next(ln for ln in lines if "v1" in ln)
    na = next(ln for ln in lines if "v2" in ln)
    assert "PARKING" in parking and "NA" in na
    assert SEVERITY_STYLE["PARKING"] == "bold red" and "\x1b[1;31m" in parking
    assert SEVERITY_STYLE["NA"] == "green" and "\x1b[32m" in na and "\x1b[1;31m" not in na
