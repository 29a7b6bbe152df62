#!/usr/bin/env python
"""Build the book without the exercises' solutions, for a course.

Copies the book folder (its pages, results and models; not ``_build``) to ``<output>/``, replaces
every solution block (a ``{admonition} Solution`` fenced with three or more backticks, as every
chapter writes them) by one line saying that it is left out, and builds that copy with
``scripts/build_book.py`` (every chapter executed, warnings are errors). The exercises themselves
stay.

Usage::

    python scripts/student_book.py            # HTML in book/_build/student/_build/html
    python scripts/student_book.py --quick    # tiny scale (SSPE_QUICK=1)

Exit status: 0 when the book built cleanly, 1 otherwise (as ``build_book.py``).
"""

from __future__ import annotations

import re
import shutil
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import build_book  # noqa: E402  (scripts/ is not a package)

REPO = Path(__file__).resolve().parents[1]
_OPEN = re.compile(r"^(?P<indent>\s*)(?P<fence>`{3,}|~{3,})\{admonition\}\s+Solution\b.*$")
LEFT_OUT = "*The solution is left out of this edition.*"


def strip_solutions(text: str) -> tuple[str, int]:
    """``text`` with each solution block replaced by :data:`LEFT_OUT` (same indentation), and how many.

    A block opens with ``<indent><fence>{admonition} Solution`` and closes at the first later line
    that is the same fence alone (inner code fences are shorter, so they do not close it).
    Blocks with inner code use four backticks, the others three.

    Raises:
        ValueError: a solution block that is never closed (the page would swallow the rest).
    """
    lines, out, count, i = text.splitlines(keepends=True), [], 0, 0
    while i < len(lines):
        start = _OPEN.match(lines[i].rstrip("\n"))
        if not start:
            out.append(lines[i])
            i += 1
            continue
        close = re.compile(rf"^\s*{re.escape(start['fence'])}\s*$")
        end = next((j for j in range(i + 1, len(lines)) if close.match(lines[j].rstrip("\n"))), None)
        if end is None:
            raise ValueError(f"line {i + 1}: a solution block opened with {start['fence']} is never closed")
        out.append(f"{start['indent']}{LEFT_OUT}\n")
        count, i = count + 1, end + 1
    return "".join(out), count


def prepare(book: Path, output: Path) -> int:
    """Copy ``book`` to ``output`` without its build folder and strip the solutions of every page;
    returns the number of solution blocks left out."""
    book, output = Path(book).resolve(), Path(output).resolve()
    if output == book or book in output.parents and not output.is_relative_to(book / "_build"):
        raise ValueError(f"--output {output} must lie outside the book folder {book} (or in its _build)")
    if output.exists():
        shutil.rmtree(output)
    shutil.copytree(book, output, ignore=shutil.ignore_patterns("_build", ".ipynb_checkpoints", "__pycache__"))
    total = 0
    for page in sorted(output.glob("*.md")):
        text, count = strip_solutions(page.read_text(encoding="utf8"))
        if count:
            page.write_text(text, encoding="utf8")
            total += count
    return total


def main(argv: list[str] | None = None) -> int:
    args = build_book.build_parser(
        __doc__.split("\n\n")[0],
        "folder for the stripped copy and its _build/ (default: book/_build/student)").parse_args(argv)
    output = args.output or args.book / "_build" / "student"
    try:
        count = prepare(args.book, output)
        print(f"student edition: {count} solution(s) left out; sources in {output}")
        result = build_book.build_book(output, output, quick=args.quick, timeout=args.timeout)
    except (FileNotFoundError, ValueError) as exc:
        print(f"student book build FAILED before it started: {exc}", file=sys.stderr)
        return 1
    return build_book.finish(result, args.record_times, ["python", "scripts/student_book.py", *(argv or sys.argv[1:])])


if __name__ == "__main__":
    sys.exit(main())
