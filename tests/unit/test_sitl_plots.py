"""The offline plots: legends fixed where matplotlib's "best" search puts them, same PNGs.

What is checked: the five PNGs of a 300 s run are byte-identical to those drawn with
matplotlib's own "best" search at each drawing pass; a legend that "best" moves away from its
first candidate is fixed at the place the search found; a subset of the figures can be drawn.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from sitl import plots
from sitl.offline import run
from sitl.scenario import load_scenario
from sitl.trace import Trace


@pytest.fixture(scope="module")
def rectangle() -> Trace:
    return run(load_scenario("rectangle_fault_free"))


def test_plots_are_byte_identical_to_matplotlibs_best(rectangle: Trace, tmp_path: Path,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    fixed = plots.write_plots(rectangle, tmp_path / "fixed")
    assert [p.name for p in fixed] == [f"{n}.png" for n in plots.FIGURES]
    monkeypatch.setattr(plots, "_fix_legends", lambda fig: None)
    searched = plots.write_plots(rectangle, tmp_path / "searched")
    for a, b in zip(fixed, searched, strict=True):
        assert a.read_bytes() == b.read_bytes(), a.name


def test_a_legend_is_fixed_where_best_puts_it(tmp_path: Path) -> None:
    """Curves filling the upper half push "best" below them: the legend is fixed at a lower
    place, and the PNG equals the one matplotlib's search draws."""
    import matplotlib.pyplot as plt

    t = np.linspace(0.0, 300.0, 30_001)

    def draw(fix: bool) -> tuple[Path, object]:
        fig, ax = plt.subplots(figsize=(9, 3))
        ax.plot(t, 1.0 + 0.2 * np.sin(t), label="up")
        ax.plot(t, np.full_like(t, -1.0), label="floor")
        ax.set_ylim(-1.2, 1.3)
        leg = ax.legend()
        fig.tight_layout()
        if fix:
            plots._fix_legends(fig)
        p = tmp_path / f"{fix}.png"
        fig.savefig(p, dpi=plots.SAVE_DPI)
        plt.close(fig)
        return p, leg._loc  # the fixed code (0 = still searching)

    (fixed, code), (searched, _) = draw(True), draw(False)
    assert code not in (0, 1, 2), code  # neither left to the search nor one of the upper corners
    assert fixed.read_bytes() == searched.read_bytes()


def test_a_subset_of_the_figures(rectangle: Trace, tmp_path: Path) -> None:
    short = Trace(**{**rectangle.__dict__, **{k: getattr(rectangle, k)[:500] for k in Trace._ARRAYS}})
    paths = plots.write_plots(short, tmp_path, ["rotors", "attitude"])
    assert [p.name for p in paths] == ["rotors.png", "attitude.png"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["attitude.png", "rotors.png"]
