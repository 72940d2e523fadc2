"""Matplotlib figures drawn into PNG files in one drawing pass: what every plot of the project pays.

Owns: :func:`new_figure` (a figure with the Agg canvas at its PNG's resolution, outside pyplot)
and :func:`save_png` (layout, legends, the file). Must not touch: what a figure shows (the callers:
:mod:`sitl.plots`, :mod:`tools.figures`).

Why each step (a 300 s run's curves have 30,001 samples each; the drawing, not the curves, is
most of a figure's cost):

- The figure's resolution is the PNG's: matplotlib caches the metrics of each text for one
  resolution, so the layout and the drawing lay every text out once.
- The tight layout leaves no layout engine on the figure: with one set (``Figure.tight_layout``
  leaves a placeholder) ``savefig`` runs a whole drawing pass, its rendering switched off, before
  the real one.
- Legends are left out of the layout: they lie inside their axes, which the layout counts anyway.
- A legend at ``loc="best"`` counts every vertex of its axes' curves under each candidate place,
  and matplotlib does that search each time the legend's extent is asked (four times in one
  drawing pass): each 2-D legend is searched once, after the layout, and fixed at the place found
  (:func:`fix_legends`), which draws the same pixels. A 3-D axes projects its curves only while
  it is drawn, so its legend is left to matplotlib (its first candidate is free in practice).
- The PNG is deflated at zlib level 1 (:data:`PNG_ZLIB_LEVEL`): a run's output, written once.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

#: zlib level of the PNGs: 1 deflates a figure of these plots in about half the time of Pillow's
#: default (6), for files ~25 % larger
PNG_ZLIB_LEVEL = 1


def new_figure(figsize_in: tuple[float, float], dpi: float) -> Figure:
    """An empty figure of ``figsize_in`` (width, height) [in] on the Agg canvas at ``dpi``, the
    resolution its PNG will have (no pyplot: nothing to close afterwards)."""
    fig = Figure(figsize=figsize_in, dpi=dpi)
    FigureCanvasAgg(fig)
    return fig


def fix_legends(fig: Figure) -> None:
    """Fix each legend of the figure's 2-D axes at the place it is drawn at now (for a legend at
    "best", the place its search picks with the layout as it is)."""
    legends = [leg for ax in fig.axes if ax.name != "3d" and (leg := ax.get_legend()) is not None]
    if not legends:
        return
    renderer = fig.canvas.get_renderer()  # type: ignore[attr-defined]  # Agg's canvas
    for leg in legends:
        place = leg.get_window_extent(renderer).p0
        # the codes in matplotlib's order, which also breaks its ties (the lowest wins)
        for code in range(1, len(leg.codes)):
            leg.set_loc(code)
            if np.array_equal(leg.get_window_extent(renderer).p0, place):
                break
        else:  # placed by coordinates, not at a code: there, in its anchor box's fractions
            box = leg.get_bbox_to_anchor()
            leg.set_loc((float((place[0] - box.x0) / box.width), float((place[1] - box.y0) / box.height)))


def save_png(fig: Figure, path: str | Path, dpi: float | None = None) -> Path:
    """Lay ``fig`` out tight, fix its legends and write it as the PNG ``path`` at ``dpi`` (default:
    the figure's own; a figure made at another resolution is switched to it first)."""
    if dpi is not None and dpi != fig.dpi:
        fig.set_dpi(dpi)
    for ax in fig.axes:
        if (leg := ax.get_legend()) is not None:
            leg.set_in_layout(False)
    fig.tight_layout()
    # the placeholder engine tight_layout leaves would make savefig run a drawing pass first
    fig.set_layout_engine(None)
    fix_legends(fig)
    p = Path(path)
    fig.savefig(p, dpi=fig.dpi, pil_kwargs={"compress_level": PNG_ZLIB_LEVEL})
    return p
