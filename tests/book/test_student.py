"""The student edition (``scripts/student_book.py``, ``make book-student``): the book without the
exercises' solutions."""

from __future__ import annotations

import html
import importlib.util
import re
import subprocess
import sys

import pytest

from .conftest import BOOK, BUILD_TIMEOUT_S, REPO, offline_prefix

SCRIPT = REPO / "scripts" / "student_book.py"
#: A line of chapter 1's first solution: in the full build, not in the student edition.
SOLUTION_LINE = 'occ = PAPER["table1"]["occluded"]["values"]'
#: The title line of a solution admonition in a built page.
TITLE = r'admonition-title">\s*Solution\s*<'


def _text(page) -> str:
    """A built page's text without its tags (code is highlighted token by token)."""
    return html.unescape(re.sub(r"<[^>]+>", "", page.read_text(encoding="utf8")))


def _student():
    spec = importlib.util.spec_from_file_location("student_book", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_strip_solutions_keeps_the_exercise_and_inner_fences():
    student = _student()
    text = ("1. Question one?\n\n   ````{admonition} Solution\n   :class: dropdown\n   ```python\n   x = 1\n"
            "   ```\n   Because.\n   ````\n\n2. Question two?\n\n   ````{admonition} Solution\n   :class: dropdown\n"
            "   Yes.\n   ````\nAfter.\n")
    out, count = student.strip_solutions(text)
    assert count == 2 and "x = 1" not in out and "Because" not in out and "Yes." not in out
    assert out.count(f"   {student.LEFT_OUT}\n") == 2 and "1. Question one?" in out and out.endswith("After.\n")
    assert student.strip_solutions("no exercises\n") == ("no exercises\n", 0)
    with pytest.raises(ValueError, match="line 1: a solution block .* never closed"):
        student.strip_solutions("````{admonition} Solution\nopen\n")


def test_every_solution_of_the_book_is_found(tmp_path):
    student = _student()
    pages = sorted(BOOK.glob("*.md"))
    expected = sum(p.read_text().count("{admonition} Solution") for p in pages)
    assert expected > 0 and student.prepare(BOOK, tmp_path / "copy") == expected
    assert not any("{admonition} Solution" in p.read_text() for p in (tmp_path / "copy").glob("*.md"))
    assert (tmp_path / "copy" / "results").is_dir() and not (tmp_path / "copy" / "_build").exists()
    with pytest.raises(ValueError, match="outside the book folder"):
        student.prepare(BOOK, BOOK / "student")


def test_the_student_build_has_no_solution_text(built_html, tiny_benchmark, tmp_path):
    full = built_html / "01_introduction.html"  # the full build has the solutions, so the checks can fail
    assert SOLUTION_LINE in _text(full) and re.search(TITLE, full.read_text(encoding="utf8"))
    env = {k: v for k, v in __import__("os").environ.items() if k != "SSPE_DATA"}
    env["SSPE_DATA"] = str(tiny_benchmark)
    done = subprocess.run([*offline_prefix(), sys.executable, str(SCRIPT), "--quick", "--output", str(tmp_path / "s"),
                           "--timeout", str(BUILD_TIMEOUT_S)], cwd=REPO, env=env, stdout=subprocess.PIPE,
                          stderr=subprocess.STDOUT, text=True, timeout=BUILD_TIMEOUT_S + 120)
    assert done.returncode == 0, done.stdout
    pages = sorted((tmp_path / "s" / "_build" / "html").glob("*.html"))
    assert len(pages) >= 12
    text = {p.name: _text(p) for p in pages}
    raw = {p.name: p.read_text(encoding="utf8") for p in pages}
    assert not [name for name, t in text.items() if SOLUTION_LINE in t]
    assert not [name for name, r in raw.items() if re.search(TITLE, r)]
    assert "left out of this edition" in text["01_introduction.html"]
    # the notebooks to download come from the same stripped sources
    notebooks = {p.name: p.read_text(encoding="utf8")
                 for p in (tmp_path / "s" / "_build" / "html" / "_notebooks").glob("*.ipynb")}
    full_notebook = (built_html / "_notebooks" / "01_introduction.ipynb").read_text(encoding="utf8")
    assert len(notebooks) >= 10 and "{admonition} Solution" in full_notebook
    assert not [name for name, t in notebooks.items() if "{admonition} Solution" in t]
