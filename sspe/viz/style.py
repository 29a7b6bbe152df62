"""The book's figure style, and how large a figure's text appears in the page's column.

Every chapter calls :func:`use` once. The style sets matplotlib's default sizes (text at least 9
pt, the figure 6.8 inches wide at 100 dpi: the width of the book's text column) and a
colour-blind-safe colour cycle, Okabe and Ito's eight colours (:data:`PALETTE`).

A figure wider than the column is scaled down to fit it, and so is its text.
:func:`displayed_text_pt` measures the result: a text of ``s`` points in a figure whose saved image
is ``W`` inches wide (the notebook saves the drawn extent, legends and titles outside the axes
included, plus ``savefig.pad_inches`` on each side), rendered at ``dpi``, is ``s * dpi / 72`` image pixels; the page shows the image at the scale
``k = min(1, COLUMN_PX / (W * dpi))``, and a CSS point is 96/72 CSS pixels, so the text appears
as ``s * dpi * k / 96`` points. The test of the figures (``tests/viz``) requires at least
:data:`MIN_DISPLAY_PT` for every text of every figure that ``sspe.viz`` draws.
"""

from __future__ import annotations

from contextlib import contextmanager

import matplotlib as mpl
from cycler import cycler
from matplotlib.figure import Figure
from matplotlib.text import Text

__all__ = ["COLUMN_PX", "MIN_DISPLAY_PT", "COLOURS", "PALETTE", "RC", "WIDTH_IN", "use", "context", "panels", "displayed_text_pt"]

#: Width of the book's text column at a 1280 px window, CSS pixels (measured in headless Chromium).
COLUMN_PX = 688
#: Smallest size of a figure's text as shown in the column, CSS points.
MIN_DISPLAY_PT = 9.0
#: Okabe & Ito (2008), "Color Universal Design": distinguishable with the common colour-vision deficiencies.
COLOURS = {"blue": "#0072B2", "orange": "#E69F00", "green": "#009E73", "vermillion": "#D55E00",
           "purple": "#CC79A7", "sky": "#56B4E9", "yellow": "#F0E442", "black": "#000000"}
#: The colour cycle ("C0", "C1", ...): :data:`COLOURS` in this order.
PALETTE = tuple(COLOURS.values())
#: Width of a figure that fills the column at 100 dpi, inches.
WIDTH_IN = 6.8
#: The book's matplotlib settings (:func:`use`).
RC = {
    "figure.figsize": (WIDTH_IN, 4.2), "figure.dpi": 100, "savefig.dpi": 100,
    "font.size": 10, "axes.titlesize": 10, "axes.labelsize": 10, "figure.titlesize": 11,
    "xtick.labelsize": 9, "ytick.labelsize": 9, "legend.fontsize": 9, "legend.title_fontsize": 9,
    "axes.prop_cycle": cycler(color=PALETTE), "image.cmap": "viridis",
}


def use() -> None:
    """Apply :data:`RC` to matplotlib (for the rest of the session: the chapters call it once)."""
    mpl.rcParams.update(RC)


@contextmanager
def context():
    """:data:`RC` inside a ``with`` block only (matplotlib's ``rc_context``)."""
    with mpl.rc_context(RC):
        yield


def panels(n: int, cols: int = 2, height: float = 3.0, **kwargs):
    """A figure of ``n`` panels as wide as the column, at most ``cols`` a row, each ``height`` inches.

    Returns:
        ``(fig, axes)``, axes a flat list of the ``n`` Axes in reading order (unused cells removed).
        ``kwargs`` go to ``plt.subplots`` (e.g. ``sharex``).
    """
    import matplotlib.pyplot as plt

    if int(n) != n or n < 1 or int(cols) != cols or cols < 1:
        raise ValueError(f"expected n and cols positive integers, got n={n!r}, cols={cols!r}")
    if not height > 0:
        raise ValueError(f"expected height > 0 inches, got {height!r}")
    cols = min(int(cols), int(n))
    rows = -(-int(n) // cols)
    fig, grid = plt.subplots(rows, cols, figsize=(WIDTH_IN, height * rows), squeeze=False, **kwargs)
    axes = list(grid.ravel())
    for ax in axes[n:]:
        fig.delaxes(ax)
    return fig, axes[:n]


def displayed_text_pt(fig: Figure, column_px: float = COLUMN_PX, dpi: float | None = None) -> list[tuple[float, str]]:
    """Every visible, non-empty text of a figure with the size it appears at in the page (module docstring).

    Args:
        fig: a matplotlib Figure (drawn here once, so that tick labels exist).
        column_px: width the page shows the figure at most, CSS pixels.
        dpi: the resolution the figure is rendered at (default ``savefig.dpi``, or the figure's own
            where that is ``"figure"``).

    Returns:
        ``(points, text)`` pairs, smallest first: the displayed size in CSS points and the text.
    """
    if not isinstance(fig, Figure):
        raise ValueError(f"expected a matplotlib Figure, got {type(fig).__name__}")
    if not column_px > 0:
        raise ValueError(f"expected column_px > 0, got {column_px!r}")
    if dpi is None:
        saved = mpl.rcParams["savefig.dpi"]
        dpi = fig.dpi if saved == "figure" else float(saved)
    fig.canvas.draw()
    # the notebook saves figures with bbox_inches="tight": the image is the drawn extent plus the
    # padding, so a legend or title outside the axes widens it (and shrinks everything in the page)
    width_in = fig.get_tightbbox().width + 2 * float(mpl.rcParams["savefig.pad_inches"])
    scale = min(1.0, column_px / (width_in * dpi))
    sizes = [(t.get_fontsize() * dpi * scale / 96.0, t.get_text()) for t in fig.findobj(Text)
             if t.get_visible() and t.get_text().strip() and _drawn(t)]
    return sorted(sizes)


def _drawn(text: Text) -> bool:
    """Whether a text is drawn: visible, with its Axes' axis on unless it is a title or an annotation."""
    if not text.get_visible():
        return False
    ax = text.axes
    if ax is None or ax.axison or not ax.get_visible():
        return ax is None or ax.get_visible()
    return text in ax.texts or text in (ax.title, ax._left_title, ax._right_title)
