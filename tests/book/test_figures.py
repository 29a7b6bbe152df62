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


def png_width(path) -> int:
    """The width in pixels of a PNG file, from its IHDR chunk."""
    head = path.read_bytes()[:24]
    if head[:8] != b"\x89PNG\r\n\x1a\n" or head[12:16] != b"IHDR":
        raise ValueError(f"{path}: not a PNG file")
    return int.from_bytes(head[16:20], "big")


def test_png_width_reads_the_header(tmp_path):
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(3.0, 1.0), dpi=100)
    fig.savefig(tmp_path / "f.png", dpi=100)
    plt.close(fig)
    assert png_width(tmp_path / "f.png") == 300
    (tmp_path / "x.png").write_bytes(b"GIF89a" + bytes(30))
    with pytest.raises(ValueError, match="not a PNG"):
        png_width(tmp_path / "x.png")


def test_built_figures_are_no_wider_than_the_column(built_html):
    """A figure image wider than the column is shown scaled down, and so is its text: the notebook
    saves each figure at its drawn extent plus padding (a legend or title outside the axes widens
    it). Text of 9 pt at 100 dpi shows at 9 x 100 / 96 pt unscaled, so an image may be 100/96 of the
    column wide before the smallest size the chapters use falls below 9 pt."""
    from tests.book.html import parse_html

    from sspe.viz.style import COLUMN_PX, RC

    limit = COLUMN_PX * RC["savefig.dpi"] / 96 * MIN_DISPLAY_PT / 9.0  # 716 px
    checked, wide = 0, []
    for page in sorted(built_html.glob("*.html")):
        for img in parse_html(page.read_text(encoding="utf-8")).iter("img"):
            src = img.attrs.get("src") or ""
            if not (src.startswith("_images/") and src.endswith(".png")):
                continue
            checked += 1
            width = png_width(built_html / src)
            if width > limit:
                wide.append(f"{page.name}: {src} is {width} px wide ({(img.attrs.get('alt') or '')[:60]!r})")
    assert checked >= 30, f"expected the chapters' figures, found {checked} PNG images"
    assert not wide, f"figures wider than {limit:.0f} px (the {COLUMN_PX} px column):\n" + "\n".join(wide)
