r"""The book's figure style: one look for every plot and schematic.

Figures are as wide as the book's text column (:data:`COLUMN_WIDTH`), several
panels are stacked rather than squeezed side by side, fonts stay readable at the
rendered width, colours come from the Okabe–Ito palette (distinguishable with
every common colour-vision deficiency), and a notebook shows its figures as
SVG, so they stay sharp at any zoom.

>>> import matplotlib
>>> matplotlib.use("Agg")
>>> use_book_style()
>>> import matplotlib.pyplot as plt
>>> fig, axes = column_figure(3)
>>> [float(round(v, 2)) for v in fig.get_size_inches()], len(axes)
([6.5, 6.8], 3)
>>> plt.close(fig)
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from pandalab._checks import as_count, as_positive

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

COLUMN_WIDTH = 6.5
"""Width of a figure [in], the text column of the rendered book."""
PANEL_HEIGHT = 2.2
"""Height of one panel of a stacked figure [in]."""
PALETTE = ("#0072B2", "#D55E00", "#009E73", "#CC79A7", "#56B4E9", "#E69F00", "#000000")
"""Okabe and Ito's colour-blind-safe palette, without its yellow (too pale on white
for thin lines)."""
JOINT_COLOURS = PALETTE
"""The colour of each of the seven joints, the same on every page."""

RC_PARAMS = {
    "figure.figsize": (COLUMN_WIDTH, 2.8),
    "figure.dpi": 100,
    "savefig.dpi": 200,
    "savefig.bbox": "tight",
    "font.size": 10,
    "axes.titlesize": 10,
    "axes.labelsize": 10,
    "xtick.labelsize": 9,
    "ytick.labelsize": 9,
    "legend.fontsize": 9,
    "legend.framealpha": 0.9,
    "axes.prop_cycle": None,  # set from PALETTE in use_book_style
    "axes.grid": True,
    "grid.alpha": 0.3,
    "lines.linewidth": 1.4,
    "image.interpolation": "nearest",   # a matrix's entries as crisp squares
    "svg.hashsalt": "pandalab",         # the same SVG for the same figure
}
"""The matplotlib settings :func:`use_book_style` applies."""


def use_book_style() -> None:
    """Apply the book's style to matplotlib, and show notebook figures as SVG.

    Sets :data:`RC_PARAMS` (column width, font sizes, the palette) and, when
    running in IPython, the inline backend's figure format to SVG.
    """
    import matplotlib as mpl
    from cycler import cycler

    mpl.rcParams.update({**RC_PARAMS, "axes.prop_cycle": cycler(color=PALETTE)})
    try:
        from IPython import get_ipython
        from matplotlib_inline.backend_inline import set_matplotlib_formats
    except ImportError:
        return
    if get_ipython() is not None:
        set_matplotlib_formats("svg")


def column_figure(nrows: int = 1, *, height: float = PANEL_HEIGHT,
                  sharex: bool = False) -> tuple[Figure, list[Axes]]:
    """A column-wide figure of ``nrows`` panels stacked vertically.

    Parameters
    ----------
    nrows : int
        Number of panels, at least 1.
    height : float
        Height of one panel [in].
    sharex : bool
        Whether the panels share their x axis (a time axis, say).

    Returns
    -------
    (Figure, list of Axes)
        The axes from top to bottom, a list even for one panel.
    """
    import matplotlib.pyplot as plt

    nrows = as_count(nrows, "nrows", 1)
    height = as_positive(height, "height")
    fig, axes = plt.subplots(nrows, 1, figsize=(COLUMN_WIDTH, nrows * height + 0.2),
                             sharex=sharex, squeeze=False)
    return fig, list(axes[:, 0])
