"""The offline plots: what each figure shows, drawn in one pass with legends where matplotlib's
"best" search puts them.

What is checked: each of the five figures has its axes, labels, legend entries and every
sample of its curves (nothing thinned); the PNGs of a 300 s run are byte-identical to those
drawn with matplotlib's own "best" search at drawing time, and have the figure's size at
SAVE_DPI; a legend that "best" moves away from its first candidate is fixed at the place the
search found, and one placed by coordinates stays there; ``save_png`` draws a figure once and
searches each 2-D legend once, with the layout ``tight_layout`` makes, and so do the paper's
figures (tools.figures) at their 110 dpi; a subset of the figures can be drawn.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from matplotlib.figure import Figure
from matplotlib.legend import Legend
from PIL import Image

from sitl import plots, png_figure
from sitl.offline import run
from sitl.scenario import load_scenario
from sitl.trace import Trace

#: per figure: each axes' (x label, y label, legend entries), top to bottom
CONTENT = {
    "trajectory": [("x north [m]", "y west [m]", ["reference", "vehicle"]),
                   ("t [s]", "|position error| [m]", [])],
    "attitude": [("", "roll phi [deg]", ["true", "measured"]), ("", "pitch theta [deg]", []),
                 ("t [s]", "yaw psi [deg]", [])],
    "altitude": [("", "z [m]", ["measured", "true", "reference"]), ("", "vz [m/s]", []),
                 ("t [s]", "U_T commanded [N]", [])],
    "rotors": [("", "commanded ω² [rad²/s²]", [f"rotor {i}" for i in range(1, 5)]),
               ("t [s]", "effective ω² [rad²/s²]", [])],
    "fault": [("", "true fault in U", ["U_T [N]", "U_phi [N m]", "U_theta [N m]", "U_psi [N m]"]),
              ("t [s]", "rotor ω² offset [rad²/s²]", [f"rotor {i}" for i in range(1, 5)])],
}
#: curves of the trace per axes (the events' vertical lines are drawn besides)
CURVES = {"trajectory": [2, 1], "attitude": [2, 2, 2], "altitude": [3, 1, 1], "rotors": [4, 4],
          "fault": [4, 4]}


@pytest.fixture(scope="module")
def rectangle() -> Trace:
    return run(load_scenario("rectangle_fault_free"))


@pytest.mark.parametrize("name", list(plots.FIGURES))
def test_each_figure_shows_its_curves_labels_and_legends(rectangle: Trace, name: str) -> None:
    fig = plots.FIGURES[name](rectangle)
    assert len(fig.axes) == len(CONTENT[name])
    n = len(rectangle.time_s)
    for ax, (xlabel, ylabel, entries), curves in zip(fig.axes, CONTENT[name], CURVES[name], strict=True):
        assert (ax.get_xlabel(), ax.get_ylabel()) == (xlabel, ylabel)
        leg = ax.get_legend()
        assert ([t.get_text() for t in leg.get_texts()] if leg else []) == entries
        samples = [len(line.get_xdata()) for line in ax.get_lines() if len(line.get_xdata()) > 2]
        assert samples == [n] * curves  # every sample drawn


def test_plots_are_byte_identical_to_matplotlibs_best(rectangle: Trace, tmp_path: Path,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    fixed = plots.write_plots(rectangle, tmp_path / "fixed")
    assert [p.name for p in fixed] == [f"{n}.png" for n in plots.FIGURES]
    for p in fixed:
        fig = plots.FIGURES[p.stem](rectangle)
        width_in, height_in = fig.get_size_inches()
        assert Image.open(p).size == (round(width_in * plots.SAVE_DPI), round(height_in * plots.SAVE_DPI))
    monkeypatch.setattr(png_figure, "fix_legends", lambda fig: None)
    searched = plots.write_plots(rectangle, tmp_path / "searched")
    for a, b in zip(fixed, searched, strict=True):
        assert a.read_bytes() == b.read_bytes(), a.name


def _legend_figure(loc: str | tuple[float, float]) -> tuple[Figure, Legend]:
    """Curves filling the upper half of a wide axes, and their legend at ``loc``."""
    t = np.linspace(0.0, 300.0, 30_001)
    fig = png_figure.new_figure((9, 3), plots.SAVE_DPI)
    ax = fig.subplots()
    ax.plot(t, 1.0 + 0.2 * np.sin(t), label="up")
    ax.plot(t, np.full_like(t, -1.0), label="floor")
    ax.set_ylim(-1.2, 1.3)
    return fig, ax.legend(loc=loc)


def test_a_legend_is_fixed_where_best_puts_it(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """"best" puts the legend below the curves: fixed at a lower place, the PNG equals the one
    matplotlib's search draws."""
    fig, leg = _legend_figure("best")
    fixed = png_figure.save_png(fig, tmp_path / "fixed.png")
    assert leg._loc not in (0, 1, 2), leg._loc  # neither left to the search nor an upper corner
    monkeypatch.setattr(png_figure, "fix_legends", lambda fig: None)
    fig, leg = _legend_figure("best")
    searched = png_figure.save_png(fig, tmp_path / "searched.png")
    assert leg._loc == 0
    assert fixed.read_bytes() == searched.read_bytes()


def test_a_legend_placed_by_coordinates_stays_there(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    fig, _ = _legend_figure((0.3, 0.45))
    fixed = png_figure.save_png(fig, tmp_path / "fixed.png")
    monkeypatch.setattr(png_figure, "fix_legends", lambda fig: None)
    fig, _ = _legend_figure((0.3, 0.45))
    assert fixed.read_bytes() == png_figure.save_png(fig, tmp_path / "as_placed.png").read_bytes()


def _count_passes(monkeypatch: pytest.MonkeyPatch) -> dict[str, int]:
    """Count drawing passes and 2-D legend searches from now on."""
    calls = {"draw": 0, "search": 0}
    draw, search = Figure.draw, Legend._find_best_position

    def counted_draw(self: Figure, *args: object) -> None:
        calls["draw"] += 1
        draw(self, *args)  # type: ignore[arg-type]

    def counted_search(self: Legend, *args: object) -> tuple[float, float]:
        calls["search"] += self.axes.name != "3d"
        return search(self, *args)  # type: ignore[arg-type]

    monkeypatch.setattr(Figure, "draw", counted_draw)
    monkeypatch.setattr(Legend, "_find_best_position", counted_search)
    return calls


def test_one_drawing_pass_one_search_per_legend_the_tight_layout(rectangle: Trace, tmp_path: Path,
                                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    calls = _count_passes(monkeypatch)
    fig = plots.FIGURES["fault"](rectangle)  # two 2-D legends at "best"
    png_figure.save_png(fig, tmp_path / "fault.png")
    assert calls == {"draw": 1, "search": 2}
    assert fig.get_layout_engine() is None
    ref = plots.FIGURES["fault"](rectangle)
    ref.tight_layout()
    assert vars(fig.subplotpars) == vars(ref.subplotpars)


def test_the_papers_figures_are_drawn_the_same_way(rectangle: Trace, tmp_path: Path,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    from tools import figures

    calls = _count_passes(monkeypatch)
    path = figures.attitude_altitude_figure(tmp_path, rectangle)  # its z legend at "best"
    assert calls == {"draw": 1, "search": 1}
    assert Image.open(path).size == (8 * figures.SAVE_DPI, 7 * figures.SAVE_DPI)


def test_a_subset_of_the_figures(rectangle: Trace, tmp_path: Path) -> None:
    short = Trace(**{**rectangle.__dict__, **{k: getattr(rectangle, k)[:500] for k in Trace._ARRAYS}})
    paths = plots.write_plots(short, tmp_path, ["rotors", "attitude"])
    assert [p.name for p in paths] == ["rotors.png", "attitude.png"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["attitude.png", "rotors.png"]
