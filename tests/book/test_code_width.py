"""The code of every chapter fits the book's text column: no line of a code cell over 88 characters
(the cell's option header, between ``---`` lines, is metadata and may be longer)."""

from __future__ import annotations

import re

from .conftest import BOOK

MAX_COLUMNS = 88
FENCE = re.compile(r"^```\{code-cell\}")


def long_code_lines(text: str, name: str = "page") -> list[str]:
    """``name:line: N characters`` for each code-cell line longer than :data:`MAX_COLUMNS`."""
    out, inside, header, lines = [], False, False, text.split("\n")
    for number, line in enumerate(lines, 1):
        if not inside:
            if FENCE.match(line):
                inside, header = True, number < len(lines) and lines[number] == "---"
                first = number + 1  # the header, if any, starts on the next line
            continue
        if line.startswith("```"):
            inside = False
            continue
        if header:
            if line == "---" and number != first:
                header = False
            continue
        if line.startswith(":") and re.match(r"^:[\w-]+:", line):  # a `:tags: [...]` option line
            continue
        if len(line) > MAX_COLUMNS:
            out.append(f"{name}:{number}: {len(line)} characters")
    return out


def test_the_check_skips_headers_and_prose_and_catches_a_long_line():
    text = "\n".join(["prose " * 30, "```{code-cell} ipython3", "---", "mystnb:", "  image:",
                      "    alt: \"" + "a" * 120 + "\"", "---", "x = 1", "y = '" + "b" * 100 + "'", "```",
                      "```{code-cell} ipython3", ":tags: [hide-input]", "z = 2", "```"])
    assert long_code_lines(text, "t") == ["t:9: 106 characters"]


def test_code_cells_fit_88_columns():
    problems = [p for path in sorted(BOOK.glob("*.md")) for p in long_code_lines(path.read_text(encoding="utf8"),
                                                                                  path.name)]
    assert not problems, f"{len(problems)} code lines over {MAX_COLUMNS} characters:\n" + "\n".join(problems)
