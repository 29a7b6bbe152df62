"""The chapters' own figures fit the page: no wider than the text column, no text below 9 pt.

The figures that ``sspe.viz`` draws are measured where they are drawn (``tests/viz/conftest.py``,
``sspe.viz.style.displayed_text_pt``). The chapters' cells that make a figure themselves are
checked here from their source: a literal width at most :data:`sspe.viz.style.WIDTH_IN` inches
(or a width computed from it), and every literal font size at least 9 points. Every chapter that
draws applies the book's style (``style.use()``).
"""

from __future__ import annotations

import re

import pytest

from sspe.viz.style import MIN_DISPLAY_PT, WIDTH_IN

from .conftest import BOOK

CODE_CELL = re.compile(r"^```\{code-cell\}[^\n]*\n(.*?)^```", re.M | re.S)
FIGSIZE = re.compile(r"figsize=\(([^,]+),")
FONTSIZE = re.compile(r"fontsize=([0-9.]+)")
PAGES = sorted(BOOK.glob("*.md"))


def code(page) -> str:
    return "\n".join(CODE_CELL.findall(page.read_text(encoding="utf8")))


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.stem)
def test_chapter_figures_fit_the_column(page):
    source = code(page)
    wide = []
    for width in FIGSIZE.findall(source):
        width = width.strip()
        if "WIDTH_IN" in width:
            continue
        try:
            value = float(width)
        except ValueError:
            wide.append(f"{width!r} (not a number: compute it from style.WIDTH_IN)")
            continue
        if value > WIDTH_IN + 1e-9:
            wide.append(f"{value:g} in")
    small = [size for size in FONTSIZE.findall(source) if float(size) < MIN_DISPLAY_PT]
    assert not wide, f"{page.name}: figures wider than the column's {WIDTH_IN} in: {wide}"
    assert not small, f"{page.name}: font sizes below {MIN_DISPLAY_PT:g} pt: {small}"
    if "plt." in source or "matplotlib" in source:
        assert "style.use()" in source, f"{page.name} draws figures without the book's style (style.use())"
