"""Tests of the book build: the real book at the tiny scale, and the driver's failure reports."""

from __future__ import annotations

import html
import re
import shutil
import textwrap

import pytest

from .conftest import BOOK, run_driver

FRONT_MATTER = textwrap.dedent("""\
    ---
    jupytext:
      text_representation:
        extension: .md
        format_name: myst
    kernelspec:
      display_name: Python 3
      language: python
      name: python3
    ---
    """)


def page(title: str, code: str, front_matter: bool = True) -> str:
    """A MyST notebook with one code cell."""
    return (FRONT_MATTER if front_matter else "") + f"\n# {title}\n\n```{{code-cell}} ipython3\n{code}\n```\n"


def small_book(root, chapters: dict[str, str]) -> None:
    """The real ``_config.yml`` (and the bibliography it names) with a one-cell root page and
    ``chapters`` (docname -> page text)."""
    root.mkdir(parents=True, exist_ok=True)
    (root / "_config.yml").write_text((BOOK / "_config.yml").read_text())
    (root / "references.bib").write_text((BOOK / "references.bib").read_text())  # bibtex_bibfiles of the config
    shutil.copytree(BOOK / "_ext", root / "_ext", ignore=shutil.ignore_patterns("__pycache__"))
    toc = "format: jb-book\nroot: index\n"
    if chapters:
        toc += "chapters:\n" + "".join(f"  - file: {name}\n" for name in chapters)
    (root / "_toc.yml").write_text(toc)
    (root / "index.md").write_text(page("Root", "print('root page')"))
    for name, text in chapters.items():
        (root / f"{name}.md").write_text(text)


def test_quick_book_builds(quick_book):
    assert quick_book.process.returncode == 0, quick_book.failure
    out = quick_book.process.stdout
    notebooks = [c.docname for c in quick_book.chapters if c.is_notebook]
    assert "index" in notebooks
    for name in notebooks:  # one progress line per executed chapter, with its time
        assert re.search(rf"^\[\d+/{len(notebooks)}\] {re.escape(name)} \.\.\. [0-9.]+ s$", out, re.M), out
    assert f"open file://{quick_book.html_dir / 'index.html'}" in out


def test_quick_book_records_each_chapters_time(built_html, quick_book):
    """--record-times: every executed chapter's time, the scale and the command, from the progress lines."""
    from sspe.bench.book import read_chapter_times

    record = read_chapter_times(quick_book.times_path)
    notebooks = [c.docname for c in quick_book.chapters if c.is_notebook]
    assert record["scale"] == "tiny" and sorted(record["chapters"]) == sorted(notebooks)
    for name, seconds in record["chapters"].items():  # the same seconds as the chapter's progress line
        shown = re.search(rf"^\[\d+/\d+\] {re.escape(name)} \.\.\. ([0-9.]+) s$", quick_book.process.stdout, re.M)
        assert abs(float(shown.group(1)) - seconds) <= 0.5 + 0.05 * seconds, (name, seconds, shown.group(0))
    assert sum(record["chapters"].values()) <= record["total_s"]
    assert "--record-times" in record["provenance"]["command"]


def test_quick_book_pages_exist_and_ran_at_tiny_scale(built_html, quick_book):
    for chapter in quick_book.chapters:
        assert (built_html / f"{chapter.docname}.html").is_file(), f"no page for chapter {chapter.docname}"
    # The index prints the scale from inside its kernel: SSPE_QUICK reached the notebooks.
    assert "built at the 'tiny' scale" in html.unescape((built_html / "index.html").read_text())
    assert (built_html / "_static" / "mathjax" / "tex-chtml.js").is_file(), "bundled MathJax not copied"


def test_build_leaves_the_source_tree_clean(quick_book):
    assert quick_book.new_source_files == set(), "the build wrote into book/: " + ", ".join(
        sorted(quick_book.new_source_files))


def test_broken_chapter_fails_the_build_and_is_named(tmp_path):
    book = tmp_path / "book"
    small_book(book, {
        "good_before": page("Good", "print('fine')"),
        "broken": page("Broken", "raise RuntimeError('deliberate failure in the broken chapter')"),
        "good_after": page("Also good", "print('still fine')"),
    })
    times = tmp_path / "times.json"
    done = run_driver(book, tmp_path / "out", timeout_s=300, extra=("--record-times", str(times)))
    out = done.stdout
    assert done.returncode != 0, f"a failing cell did not fail the build:\n{out}"
    assert not times.exists()  # a failed build records no times
    assert re.search(r"^\[\d/4\] broken \.\.\. FAILED", out, re.M), out
    assert "1 broken chapter(s): broken\n" in out, out
    assert "==== broken ====" in out and "RuntimeError: deliberate failure in the broken chapter" in out, out
    # --keep-going: the chapters around it still ran and are not blamed.
    for name in ("index", "good_before", "good_after"):
        assert re.search(rf"^\[\d/4\] {name} \.\.\. [0-9.]+ s$", out, re.M), out


def test_sphinx_warning_fails_the_build(tmp_path):
    book = tmp_path / "book"
    small_book(book, {"refs": FRONT_MATTER + "\n# Refs\n\nSee {ref}`no-such-label`.\n"})
    done = run_driver(book, tmp_path / "out", timeout_s=300)
    assert done.returncode != 0, done.stdout
    assert "refs.md" in done.stdout and "undefined label: 'no-such-label'" in done.stdout, done.stdout


def test_chapter_whose_cells_would_not_run_is_refused(tmp_path, driver):
    small_book(tmp_path, {"plain": page("Plain", "print(1)", front_matter=False)})
    with pytest.raises(ValueError, match=r"plain: has \{code-cell\} blocks but no jupytext front matter"):
        driver.read_chapters(tmp_path)
    done = run_driver(tmp_path, tmp_path / "out", timeout_s=60)
    assert done.returncode != 0 and "plain: has {code-cell} blocks" in done.stdout, done.stdout


def test_toc_problems_are_named(tmp_path, driver):
    small_book(tmp_path, {})
    (tmp_path / "_toc.yml").write_text("format: jb-book\nroot: index\nchapters:\n  - file: absent\n  - file: nb\n")
    (tmp_path / "nb.ipynb").write_text("{}")
    with pytest.raises(ValueError) as info:
        driver.read_chapters(tmp_path)
    assert "absent: listed in _toc.yml but no absent.md exists" in str(info.value)
    assert "nb: nb.ipynb is an .ipynb" in str(info.value)
    (tmp_path / "_toc.yml").unlink()
    with pytest.raises(FileNotFoundError, match="table of contents"):
        driver.read_chapters(tmp_path)


def test_read_chapters_follows_the_toc_order(tmp_path, driver):
    small_book(tmp_path, {"b_second": page("B", "1"), "a_third": "# Plain page, no code\n"})
    chapters = driver.read_chapters(tmp_path)
    assert [c.docname for c in chapters] == ["index", "b_second", "a_third"]
    assert [c.is_notebook for c in chapters] == [True, True, False]
