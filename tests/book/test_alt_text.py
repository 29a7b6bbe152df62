"""Every image of the built book has alt text that describes it: not empty, not its file name.

The figures of the chapters are cell outputs; their alt text comes from the cell's
``mystnb: image: alt:`` metadata (myst-nb), written beside the code that draws them.
"""

from __future__ import annotations

from pathlib import PurePosixPath
from urllib.parse import unquote, urlsplit

from tests.book.html import parse_html


def alt_problems(page_name: str, text: str) -> list[str]:
    """One line per ``<img>`` of a page whose alt text is missing, empty or its file name."""
    problems = []
    for img in parse_html(text).iter("img"):
        src = img.attrs.get("src") or ""
        alt = (img.attrs.get("alt") or "").strip()
        name = PurePosixPath(unquote(urlsplit(src).path)).name
        if not alt:
            problems.append(f"{page_name}: <img src={src!r}> has no alt text")
        elif alt in (name, PurePosixPath(name).stem) or alt.lower().endswith((".png", ".jpg", ".svg")):
            problems.append(f"{page_name}: <img src={src!r}> has its file name as alt text ({alt!r})")
        elif len(alt) < 20:
            problems.append(f"{page_name}: <img src={src!r}> has an alt text too short to describe it ({alt!r})")
    return problems


def test_alt_check_catches_missing_and_file_name_alt():
    page = ('<html><body><img src="_images/abc.png" alt="abc.png"><img src="x/y.png">'
            '<img src="z.png" alt="Two panels: mask IoU and vector angle against training step."></body></html>')
    problems = alt_problems("p.html", page)
    assert len(problems) == 2 and "file name" in problems[0] and "no alt" in problems[1]


def test_every_image_of_the_book_has_descriptive_alt_text(built_html):
    pages = sorted(built_html.glob("*.html"))
    n_images = sum(len(list(parse_html(p.read_text(encoding="utf-8")).iter("img"))) for p in pages)
    assert n_images >= 30, f"expected the chapters' figures in the built pages, found {n_images} images"
    problems = [line for p in pages for line in alt_problems(p.name, p.read_text(encoding="utf-8"))]
    assert not problems, "\n".join(problems)
