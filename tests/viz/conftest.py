"""Every figure that a test of ``sspe.viz`` draws is drawn in the book's style (``sspe.viz.style``)
and checked afterwards: its smallest text must appear at least ``MIN_DISPLAY_PT`` large in the
book's column."""

from __future__ import annotations

import matplotlib.pyplot as plt
import pytest

from sspe.viz import style


@pytest.fixture(autouse=True)
def book_style_and_readable_text(monkeypatch):
    figures = []
    make = plt.figure

    def recording(*args, **kwargs):
        fig = make(*args, **kwargs)
        figures.append(fig)
        return fig

    monkeypatch.setattr(plt, "figure", recording)
    with style.context():
        yield
        small = []
        for fig in dict.fromkeys(figures):  # in order, once each
            sizes = style.displayed_text_pt(fig)
            if sizes and sizes[0][0] < style.MIN_DISPLAY_PT:
                small.append(f"{fig.get_figwidth():.1f} in wide: {sizes[0][0]:.1f} pt {sizes[0][1]!r} "
                             f"({sum(pt < style.MIN_DISPLAY_PT for pt, _ in sizes)} of {len(sizes)} texts)")
    assert not small, f"text below {style.MIN_DISPLAY_PT:g} pt in the book's column:\n" + "\n".join(small)
