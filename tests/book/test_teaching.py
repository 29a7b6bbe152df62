"""What a course needs on every chapter page: a summary box, and a difficulty mark on each exercise."""

from __future__ import annotations

import re

import pytest

from .conftest import BOOK

#: Pages that teach (the front page, the notation, the references and the build notes do not).
CHAPTERS = sorted(p.stem for p in BOOK.glob("[0-9][0-9]_*.md")) + ["paper_vs_code"]
MARKS = ("**[basic]**", "**[intermediate]**", "**[advanced]**")
ITEM = re.compile(r"^(\d+)\. (.*)$")


def exercises(text: str) -> list[str]:
    """The first line of each numbered exercise of the page's ``## Exercises`` section."""
    if "\n## Exercises" not in text:
        return []
    section = text.split("\n## Exercises", 1)[1].split("\n## ", 1)[0]
    section = re.sub(r"^(\s*)(`{3,}|~{3,}).*?^\1\2\s*$", "", section, flags=re.M | re.S)  # solutions, code
    return [m.group(2) for line in section.splitlines() if (m := ITEM.match(line))]


def test_exercise_parser_skips_solutions():
    text = "# T\n\n## Exercises\n\n1. **[basic]** One?\n\n   ```{admonition} Solution\n   2. not an item\n   ```\n" \
           "2. Two?\n\n## After\n\n3. not an exercise\n"
    assert exercises(text) == ["**[basic]** One?", "Two?"]


@pytest.mark.parametrize("name", CHAPTERS)
def test_chapter_ends_with_a_summary_box(name):
    text = (BOOK / f"{name}.md").read_text(encoding="utf8")
    assert "```{admonition} Summary" in text, f"{name}.md has no summary box"
    if "\n## Exercises" in text:  # the summary closes the teaching part, before the exercises
        assert text.index("```{admonition} Summary") < text.index("\n## Exercises"), name


@pytest.mark.parametrize("name", CHAPTERS)
def test_every_exercise_is_marked_with_its_difficulty(name):
    items = exercises((BOOK / f"{name}.md").read_text(encoding="utf8"))
    unmarked = [item[:60] for item in items if not item.startswith(MARKS)]
    assert not unmarked, f"{name}.md: exercises without a difficulty mark {MARKS}: {unmarked}"
