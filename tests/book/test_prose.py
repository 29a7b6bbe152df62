"""No result is typed into a chapter's prose: a number that describes a result (a recall, an error,
an angle, a count of images or seeds, a time) is written by the page's code, which reads it from the
result files (``display(Markdown(...))`` in a code cell, the book's one way of computed prose), so
that it cannot go stale when the files are regenerated.

The check reads the prose a reader sees - paragraphs, lists, tables, admonitions, exercise solutions
and the figures' alt texts - and leaves out code cells, other fenced code, math, inline code and
links. It flags a number with a unit of a result (``%``, points, mm, cm, degrees, px, images,
instances, seeds, networks, steps, epochs, seconds, minutes, hours) and a decimal number standing
alone; :data:`ALLOWED` lists, each with its reason, the typed numbers that are not results.
"""

from __future__ import annotations

import re

import pytest

from .conftest import BOOK

#: Every page of the book (the teaching chapters and the front, install, notation, reference pages).
PAGES = sorted(p.name for p in BOOK.glob("*.md") if p.name != "conf_notes.md")

_FENCE = re.compile(r"^\s*(`{3,}|~{3,})\s*(.*)$")
_PROSE_DIRECTIVES = ("{admonition}", "{note}", "{tip}", "{warning}", "{important}", "{hint}", "{caution}",
                     "{seealso}", "{attention}", "{figure}", "{dropdown}", "{epigraph}")
_ALT = re.compile(r'^\s*alt:\s*"(.*)"\s*$')

_UNIT = (r"%|percent\b|points?\b|pts\b|mm\b|cm\b|deg\b|degrees?\b(?! of freedom)|°|px\b|pixels?\b|images?\b|instances?\b|"
         r"seeds?\b|networks?\b|steps?\b|epochs?\b|s\b|ms\b|seconds?\b|min\b|minutes?\b|hours?\b|h\b|GPU-hours\b")
_WORDS = r"two|three|four|five|six|seven|eight|nine|ten|eleven|twelve|twenty|a hundred|a thousand"
#: A typed result: a number (or a number word before a count) with a result's unit, or a decimal alone.
TYPED = re.compile(rf"(?<![\w.,/-])(?:\d+(?:[.,]\d+)*(?:\s*[-–]\s*\d+(?:[.,]\d+)*)?\s*(?:{_UNIT})"
                   rf"|(?:{_WORDS})\s+(?:seeds|networks)\b"
                   rf"|\d*\.\d{{2,}}\b)", re.I)

#: Typed numbers that are not results: (a pattern of the text around them, why it is not a result).
#: A hit is allowed when an entry's pattern matches the text around it.
ALLOWED = (
    (r"\b10 % of (the|its|the object's) (object's )?diameter|at 10 % of \*\*PVNet's\*\* diameters|"
     r"below 10 %\s+of the object",
     "the ADD(-S) 0.1 d threshold: the metric's definition"),
    (r"10-30 %|30-90 %", "the random-erasing fractions of Table 2's variants (sspe.config)"),
    (r"50, 75 and 90 (%|percent)|50/75/90 %|50 %, 75 % and 90 %|50, 75, 90 %|at 90 % of the run|"
     r"last 10 % of the",
     "the paper's learning-rate milestones (Section 3.1)"),
    (r"\b(300|240|20) epochs|every 20\b", "the paper's schedule and its authors' committed config"),
    (r"after 1200 images|fewer than 1200 images", "where the authors' code stops its evaluation"),
    (r"1214 images", "the size of Occlusion LINEMOD's test set (BOP lmo)"),
    (r"20000 images per object", "the size of the paper's training data"),
    (r"\b5 px\b", "the 2D projection threshold (sspe.metrics.PROJ2D_THRESHOLD_PX)"),
    (r"95 % (t-)?interval", "the level of the intervals"),
    (r"\b0\.01\b", "the paper's pose-loss weight lambda_p (Eq. 7)"),
    (r"cosine 0\.99|0\.99 \(about 8 degrees\)|cone of 25 degrees \(cos 0\.9\)",
     "the inlier threshold of RANSAC voting and its angle"),
    (r"a 10 mm error then", "a worked example of the equation, lambda_p times 10 mm"),
    (r"less than 10 % visible|rule of 10 percent visible", "the BOP challenge's visibility rule"),
    (r"\(\+1 px noise\)", "the input noise of the keypoint reference row (sspe.experiments.references)"),
    (r"a 1 % error in its distance", "a worked example of the pinhole model: depth is inverse to size"),
    (r"from 0 to 180 degrees", "the range plotted of an equation, cos(theta)"),
    (r"10-2000 mm", "the range of diameters the custom-object command accepts"),
)


def _strip(text: str) -> str:
    """A prose line without inline code, inline math, links' targets and HTML comments."""
    text = re.sub(r"`[^`]*`", " ", text)
    text = re.sub(r"\$[^$]*\$", " ", text)
    text = re.sub(r"\]\([^)]*\)", "]", text)
    text = re.sub(r"<!--.*?-->", " ", text)
    text = re.sub(r"arXiv:\S+", " ", text)
    text = re.sub(r"Python 3\.\d+", "Python", text)
    return re.sub(r"\b\d+\s*[x×]\s*\d+\b", "SIZE", text)  # an image or window size, 640 x 480


def prose(text: str) -> list[tuple[int, str]]:
    """(line number, text) of each line of prose of a MyST page: outside the front matter, code
    cells and other code blocks, math blocks and directive options; the alt text of a figure (in a
    code cell's header) is prose too."""
    lines, out, stack, math = text.split("\n"), [], [], None
    start = 0
    if lines and lines[0].strip() == "---":
        start = next((i for i in range(1, len(lines)) if lines[i].strip() == "---"), 0) + 1
    for number, line in enumerate(lines[start:], start + 1):
        fence = _FENCE.match(line)
        if fence:
            ticks, info = fence.groups()
            if stack and not info and ticks[0] == stack[-1][0][0] and len(ticks) >= len(stack[-1][0]):
                stack.pop()
                continue
            if info:
                stack.append((ticks, not info.startswith(_PROSE_DIRECTIVES)))
                continue
        if any(code for _, code in stack):
            if (alt := _ALT.match(line)) and stack[-1][1]:
                out.append((number, alt.group(1)))
            continue
        stripped = line.strip()
        if math:
            if re.search(math, stripped):
                math = None
            continue
        if stripped.startswith("$$"):
            if not (len(stripped) > 2 and stripped.endswith("$$")):
                math = r"\$\$$"
            continue
        if stripped.startswith("\\begin{"):
            env = re.escape(stripped[len("\\begin{"):].split("}")[0])
            if not re.search(rf"\\end\{{{env}\}}", stripped):
                math = rf"\\end\{{{env}\}}"
            continue
        if re.match(r"^:[\w-]+:", stripped):  # a directive option (:class: dropdown)
            continue
        out.append((number, line))
    return out


def typed_results(text: str, name: str = "page") -> list[str]:
    """``name:line: 'hit' in '...'`` for each typed result in the page's prose not in :data:`ALLOWED`."""
    found = []
    for number, line in prose(text):
        clean = _strip(line)
        for hit in TYPED.finditer(clean):
            around = clean[max(0, hit.start() - 40):hit.end() + 40]
            if not any(re.search(pattern, around) for pattern, _ in ALLOWED):
                found.append(f"{name}:{number}: {hit.group(0)!r} in {line.strip()[:100]!r}")
    return found


PAGE = """---
jupytext:
  text_representation:
    format_name: myst
---

# A page

The heads are counted correct below 10 % of the object's diameter, with 30-90 % erasing.

```{code-cell} ipython3
---
mystnb:
  image:
    alt: "A bar chart of recalls."
---
print("42.0 % in code is fine")
```

$$
x = 0.25 \\cdot 12 \\text{ mm}
$$

See `--steps 4000` and $m = 16$; images of 640 x 480.
"""


def test_a_page_without_typed_results_passes():
    assert typed_results(PAGE) == []


@pytest.mark.parametrize("planted", [
    "The best head reaches 23.5 % on the occluded split.",
    "Its median error is 12 mm, and 4.2 degrees in rotation.",
    "The model was scored on 100 test images over three seeds.",
    "Training took 80 minutes on two cores.",
    "The silhouette difference is 0.034 in favour of the pairs.",
    "   * a list item: voting is ahead by 45.9 points",
    "| SSPE-ours | 15.0 % |",
])
def test_a_planted_result_fails(planted):
    page = PAGE + "\n" + planted + "\n"
    hits = typed_results(page, "planted")
    assert hits and all(h.startswith(f"planted:{page.count(chr(10))}:") for h in hits), hits


def test_results_in_admonitions_and_alt_texts_count_as_prose():
    admonition = "````{admonition} Solution\n:class: dropdown\n```python\nx = 0.5\n```\nIt gives 7.5 %.\n````\n"
    assert [h.split(":")[1] for h in typed_results(admonition)] == ["6"]
    alt = PAGE.replace("A bar chart of recalls.", "Bars: SSPE-ours at 15 %.")
    assert len(typed_results(alt)) == 1


@pytest.mark.parametrize("name", PAGES)
def test_no_result_is_typed_into_the_prose(name):
    hits = typed_results((BOOK / name).read_text(encoding="utf8"), name)
    assert not hits, ("typed results in the prose (write them from the page's code, or add a number "
                      "that is not a result to ALLOWED with its reason):\n" + "\n".join(hits))
