#!/usr/bin/env python
"""Build the companion's Jupyter Book, one progress line per chapter, and fail loudly.

Runs ``jupyter-book build <book> -W -n --keep-going --all`` (every chapter executed afresh; a failing
cell or any Sphinx warning fails the build), prints ``[3/10] 03_correspondences ... 42 s`` as each
chapter finishes executing, and on failure names every broken chapter with the traceback that myst-nb
saved in ``_build/html/reports/<chapter>.err.log``. Before the build it checks that each chapter will
actually be executed (a MyST notebook with jupytext ``format_name: myst``). That the built pages
load nothing from another host is checked by the book's tests (``tests/book``: a static scan of
every page and headless Chromium without network).

Usage::

    python scripts/build_book.py                 # cpu scale, HTML in book/_build/html
    python scripts/build_book.py --quick         # tiny scale (same as SSPE_QUICK=1)
    python scripts/build_book.py --output /tmp/b # HTML in /tmp/b/_build/html, source tree untouched

Exit status: 0 when the book built cleanly, 1 otherwise. The log: ``<output>/_build/build.log``.
``--record-times FILE`` writes each chapter's execution time (:mod:`sspe.bench.book`).
"""

from __future__ import annotations

import argparse
import os
import queue
import re
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[1]
JUPYTER_BOOK = "import sys; from jupyter_book.cli.main import main; sys.exit(main())"
SOURCE_SUFFIXES = (".md", ".ipynb", ".rst")

_ANSI = re.compile(r"\x1b\[[0-9;?]*[A-Za-z]")
_EXEC_START = re.compile(r"^(?P<path>.+?): Executing notebook using")
_EXEC_DONE = re.compile(r"^(?P<path>.+?): Executed notebook in [0-9.]+ seconds")
_EXEC_FAILED = re.compile(r"^(?P<path>.+?): WARNING: Executing notebook failed")
# A Sphinx message: "path:line: WARNING: text" or "WARNING: text" (traceback lines do not match).
_WARNING = re.compile(r"^(?:\S.*?: )?(?:WARNING|ERROR|CRITICAL): ")
_CODE_CELL = re.compile(r"^(`{3,}|~{3,})\s*\{code-cell\}", re.MULTILINE)


# --------------------------------------------------------------------------------------------------
# The table of contents and the chapters' front matter


@dataclass(frozen=True)
class Chapter:
    """One page of the table of contents.

    Attributes:
        docname: path relative to the book folder without suffix (``03_correspondences``).
        path: the source file.
        is_notebook: whether myst-nb executes it (MyST notebook with jupytext front matter).
    """

    docname: str
    path: Path
    is_notebook: bool


def _toc_docnames(toc: dict, book: Path) -> list[str]:
    """Docnames in reading order from a ``_toc.yml`` mapping (``jb-book`` or ``jb-article``)."""
    names: list[str] = []

    def walk(node):
        if isinstance(node, list):
            for item in node:
                walk(item)
        elif isinstance(node, dict):
            if "file" in node:
                names.append(str(node["file"]))
            if "glob" in node:
                for path in sorted(book.glob(str(node["glob"]))):
                    if path.suffix in SOURCE_SUFFIXES and "_build" not in path.parts:
                        names.append(path.relative_to(book).with_suffix("").as_posix())
            for key in ("parts", "chapters", "sections", "subtrees", "entries"):
                if key in node:
                    walk(node[key])

    if "root" not in toc:
        raise ValueError(f"expected a 'root' entry in the table of contents, got keys {sorted(toc)}")
    names.append(str(toc["root"]))
    walk(toc)
    return names


def _front_matter(text: str) -> dict:
    """The YAML front matter of a MyST file (empty when it has none)."""
    if not text.startswith("---"):
        return {}
    end = text.find("\n---", 3)
    if end < 0:
        return {}
    data = yaml.safe_load(text[3:end]) or {}
    return data if isinstance(data, dict) else {}


def read_chapters(book: Path) -> list[Chapter]:
    """The pages listed in ``book/_toc.yml``, checked so that every code cell will run.

    Args:
        book: the book folder (holds ``_config.yml`` and ``_toc.yml``).

    Returns:
        The chapters in reading order.

    Raises:
        FileNotFoundError: the toc or a page it lists is missing.
        ValueError: a page is a committed ``.ipynb``, or has ``{code-cell}`` blocks but lacks the
            jupytext front matter (``format_name: myst``) without which myst-nb silently skips it.
    """
    toc_path = book / "_toc.yml"
    if not toc_path.is_file():
        raise FileNotFoundError(f"expected a table of contents at {toc_path}")
    toc = yaml.safe_load(toc_path.read_text(encoding="utf8")) or {}
    chapters, problems = [], []
    for name in _toc_docnames(toc, book):
        stem = name[: -len(Path(name).suffix)] if Path(name).suffix in SOURCE_SUFFIXES else name
        candidates = [book / (stem + suffix) for suffix in SOURCE_SUFFIXES]
        path = next((p for p in candidates if p.is_file()), None)
        if path is None:
            problems.append(f"{stem}: listed in {toc_path.name} but no {stem}.md exists in {book}")
            continue
        if path.suffix == ".ipynb":
            problems.append(f"{stem}: {path.name} is an .ipynb; chapters are MyST Markdown notebooks (.md)")
            continue
        text = path.read_text(encoding="utf8")
        meta = _front_matter(text)
        fmt = ((meta.get("jupytext") or {}).get("text_representation") or {}).get("format_name")
        is_notebook = path.suffix == ".md" and fmt == "myst"
        if _CODE_CELL.search(text) and not is_notebook:
            problems.append(f"{stem}: has {{code-cell}} blocks but no jupytext front matter with "
                            f"'format_name: myst', so its cells would never run")
        chapters.append(Chapter(stem, path, is_notebook))
    if problems:
        raise ValueError("table of contents problems:\n  " + "\n  ".join(problems))
    return chapters


# --------------------------------------------------------------------------------------------------
# Running the build


@dataclass
class BuildResult:
    """What one build did.

    Attributes:
        returncode: exit status of jupyter-book (None when it was stopped by the timeout).
        html_dir: the built HTML folder.
        log_path: the full build log.
        seconds: wall time of the build.
        executed: docname -> seconds for chapters that executed without error.
        failed: docname -> traceback text (from reports/*.err.log, else the log) of broken chapters.
        warnings: Sphinx warnings and errors other than the execution failures.
        log_tail: the last lines of the log (shown when the build died without a named cause).
        scale: the scale the chapters ran at (``sspe.scale``).
    """

    returncode: int | None
    html_dir: Path
    log_path: Path
    seconds: float
    executed: dict[str, float] = field(default_factory=dict)
    failed: dict[str, str] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    log_tail: list[str] = field(default_factory=list)
    scale: str = ""

    @property
    def ok(self) -> bool:
        return self.returncode == 0 and not self.failed


def _format_seconds(seconds: float) -> str:
    return f"{seconds:.1f} s" if seconds < 10 else f"{seconds:.0f} s"


def _cell_error(report_text: str) -> str:
    """The failing cell and its traceback from a myst-nb report, without colours or the executor's frames."""
    text = _ANSI.sub("", report_text)
    marker = text.find("An error occurred while executing the following cell:")
    return text[marker:] if marker >= 0 else text


def _docname(path_text: str, book: Path) -> str:
    path = Path(path_text.strip())
    try:
        return path.resolve().relative_to(book.resolve()).with_suffix("").as_posix()
    except ValueError:
        return path.stem


def _scale_of(env: dict[str, str]) -> tuple[str, Path, bool]:
    """Scale name, data root and whether the data exist, as ``sspe.scale`` sees them under ``env``."""
    from sspe import scale  # the one reader of SSPE_QUICK / SSPE_DATA

    keys = (scale.QUICK_ENV, scale.DATA_ENV)
    saved = {key: os.environ.get(key) for key in keys}
    try:
        for key in keys:
            os.environ.pop(key, None)
            if key in env:
                os.environ[key] = env[key]
        root = scale.data_root(check=False)
        return scale.scale_name(), root, (root / scale.COMPLETE_MARKER).is_file()
    finally:
        for key, value in saved.items():
            os.environ.pop(key, None)
            if value is not None:
                os.environ[key] = value


def _reader(stream, lines: queue.Queue):
    """Split the child's output on newlines and carriage returns (Sphinx's progress uses both)."""
    pending = b""
    for chunk in iter(lambda: stream.read1(65536), b""):
        pending += chunk
        *complete, pending = re.split(rb"\r\n|\r|\n", pending)
        for raw in complete:
            lines.put(raw.decode("utf8", errors="replace"))
    if pending:
        lines.put(pending.decode("utf8", errors="replace"))
    lines.put(None)


class _Progress:
    """Follows myst-nb's log lines and prints one line per executed chapter.

    A chapter starts at "Executing notebook" and succeeded if "Executed notebook in" follows before the next
    chapter or the end of Sphinx's reading phase (Sphinx holds warnings back until reading ends, so a failure
    is known by the missing success line, and confirmed by its report file).
    """

    _PHASE = re.compile(r"^(reading sources\.\.\.|looking for now-outdated|pickling environment|"
                        r"checking consistency|waiting for workers)")

    def __init__(self, book: Path, total: int, echo):
        self.book, self.total, self.echo = book, total, echo
        self.count, self.current, self.started = 0, None, 0.0
        self.executed: dict[str, float] = {}
        self.failed: list[str] = []

    def feed(self, line: str) -> bool:
        """Consume one log line; True when it was a line about execution."""
        if start := _EXEC_START.match(line):
            self._finish(ok=False)
            self.count += 1
            self.current, self.started = _docname(start["path"], self.book), time.monotonic()
            return True
        if (done := _EXEC_DONE.match(line)) and _docname(done["path"], self.book) == self.current:
            self._finish(ok=True)
            return True
        if failed := _EXEC_FAILED.match(line):
            name = _docname(failed["path"], self.book)
            if name not in self.failed:
                self.failed.append(name)
            return True
        if self._PHASE.match(line):
            self._finish(ok=False)
        return False

    def close(self) -> None:
        """The build ended (or was stopped): a chapter still running did not finish."""
        self._finish(ok=False)

    def _finish(self, ok: bool) -> None:
        if self.current is None:
            return
        seconds = time.monotonic() - self.started
        line = f"[{self.count}/{max(self.total, self.count)}] {self.current} ..."
        if ok:
            self.executed[self.current] = seconds
            self.echo(f"{line} {_format_seconds(seconds)}")
        else:
            if self.current not in self.failed:
                self.failed.append(self.current)
            self.echo(f"{line} FAILED after {_format_seconds(seconds)}")
        self.current = None


def build_book(book: Path, output: Path, *, quick: bool = False, timeout: float | None = None,
               echo=print) -> BuildResult:
    """Build the book and report per chapter.

    Args:
        book: the book folder.
        output: where ``_build/`` goes (the book folder itself for ``make book``).
        quick: set ``SSPE_QUICK=1`` for the build (the tiny scale); otherwise the caller's
            environment decides.
        timeout: seconds for the whole build; the build is stopped and reported failed past it.
        echo: receives each progress line (``print`` by default).

    Returns:
        The :class:`BuildResult`; ``result.ok`` tells success.
    """
    book, output = Path(book).resolve(), Path(output).resolve()
    chapters = read_chapters(book)
    notebooks = [c.docname for c in chapters if c.is_notebook]
    env = dict(os.environ, PYTHONUNBUFFERED="1", NO_COLOR="1")
    env.pop("FORCE_COLOR", None)
    # The chapters and the API reference (autodoc) import the sspe of this checkout, also where the
    # environment's editable install points at another one (a second git worktree).
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), *filter(None, [env.get("PYTHONPATH", "")])])
    if quick:
        env["SSPE_QUICK"] = "1"
    if env.get("SSPE_DATA", "").strip():
        # Chapters run with the book folder as working directory: hand them an absolute path.
        env["SSPE_DATA"] = str(Path(env["SSPE_DATA"].strip()).expanduser().resolve())
    scale_name, data, data_ready = _scale_of(env)

    build_dir = output / "_build"
    html_dir = build_dir / "html"
    reports = html_dir / "reports"
    build_dir.mkdir(parents=True, exist_ok=True)
    for stale in sorted(reports.rglob("*.err.log")) if reports.is_dir() else []:
        stale.unlink()
    log_path = build_dir / "build.log"
    echo(f"building {book} -> {html_dir}")
    state = "present" if data_ready else "not generated"
    echo(f"scale {scale_name!r}, data {data} ({state}); {len(notebooks)} chapter(s) to execute")

    command = [sys.executable, "-c", JUPYTER_BOOK, "build", str(book), "-W", "-n", "--keep-going", "--all",
               "--path-output", str(output)]
    started = time.monotonic()
    result = BuildResult(returncode=None, html_dir=html_dir, log_path=log_path, seconds=0.0, scale=scale_name)
    log_tail: deque[str] = deque(maxlen=40)
    tmp_log = log_path.with_name(log_path.name + ".tmp")
    progress = _Progress(book, len(notebooks), echo)
    crashed = False
    proc = subprocess.Popen(command, cwd=book, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            start_new_session=True)
    lines: queue.Queue = queue.Queue()
    threading.Thread(target=_reader, args=(proc.stdout, lines), daemon=True).start()
    try:
        with open(tmp_log, "w", encoding="utf8") as log:
            log.write("$ " + " ".join(command) + "\n")
            while True:
                remaining = None if timeout is None else timeout - (time.monotonic() - started)
                if remaining is not None and remaining <= 0:
                    raise subprocess.TimeoutExpired(command, timeout)
                try:
                    line = lines.get(timeout=remaining)
                except queue.Empty:
                    raise subprocess.TimeoutExpired(command, timeout) from None
                if line is None:
                    break
                line = _ANSI.sub("", line).rstrip()
                if not line:
                    continue
                log.write(line + "\n")
                log_tail.append(line)
                if progress.feed(line):
                    continue
                if _WARNING.match(line) and "traceback saved in" not in line:
                    result.warnings.append(line)
                elif line.startswith("Exception occurred:"):  # Sphinx itself stopped
                    crashed = True
                elif crashed and not line[:1].isspace():  # the exception, after its frames
                    result.warnings.append(f"the build stopped: {line}")
                    crashed = False
            result.returncode = proc.wait(timeout=60)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        stopped = f"build stopped by the {timeout:.0f} s timeout"
        result.warnings.append(stopped + (f" while executing {progress.current}" if progress.current else ""))
        if progress.current:
            result.failed[progress.current] = f"({stopped} while this chapter was executing)"
    except BaseException:
        os.killpg(proc.pid, signal.SIGKILL)
        raise
    finally:
        os.replace(tmp_log, log_path)
    progress.close()
    result.seconds = time.monotonic() - started
    result.executed = dict(progress.executed)
    result.failed = {name: result.failed.get(name, "") for name in progress.failed}

    for report in sorted(reports.rglob("*.err.log")) if reports.is_dir() else []:
        name = report.relative_to(reports).as_posix()[: -len(".err.log")]
        result.failed[name] = _cell_error(report.read_text(encoding="utf8", errors="replace"))
    for name in result.failed:
        if not result.failed[name]:
            result.failed[name] = "(no traceback saved: the build stopped while this chapter executed; see below)"
    if result.returncode != 0 and not result.failed and not result.warnings:
        result.log_tail = list(log_tail)
    return result


def report(result: BuildResult, echo=print) -> None:
    """Print the outcome: where to open the book, or every cause of failure."""
    if result.ok:
        echo(f"book built in {_format_seconds(result.seconds)}; open file://{result.html_dir / 'index.html'}")
        return
    echo(f"book build FAILED after {_format_seconds(result.seconds)} (full log: {result.log_path})")
    if result.failed:
        echo(f"{len(result.failed)} broken chapter(s): {', '.join(result.failed)}")
        for name, traceback in result.failed.items():
            echo(f"\n==== {name} ====\n{traceback.rstrip()}")
    for title, lines in (("warnings (the build treats each as an error)", result.warnings),
                         ("last lines of the build log", result.log_tail)):
        if lines:
            echo(f"\n{title}:\n" + "\n".join(f"  {line}" for line in lines))


def build_parser(description: str, output_help: str) -> argparse.ArgumentParser:
    """The command line of a book build (this script's and ``student_book.py``'s)."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--book", type=Path, default=REPO / "book", help="book folder (default: book/)")
    parser.add_argument("--output", type=Path, default=None, help=output_help)
    parser.add_argument("--quick", action="store_true", help="tiny scale: set SSPE_QUICK=1")
    parser.add_argument("--timeout", type=float, default=None, help="seconds for the whole build")
    parser.add_argument("--record-times", type=Path, default=None, help="after a clean build, write each "
                        "chapter's execution time to this JSON file (sspe.bench.book)")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser(__doc__.split("\n\n")[0],
                        "folder that receives _build/ (default: the book folder)").parse_args(argv)
    try:
        result = build_book(args.book, args.output or args.book, quick=args.quick, timeout=args.timeout)
    except (FileNotFoundError, ValueError) as exc:
        print(f"book build FAILED before it started: {exc}", file=sys.stderr)
        return 1
    return finish(result, args.record_times, ["python", "scripts/build_book.py", *(argv or sys.argv[1:])])


def finish(result: BuildResult, record_times: Path | None, command: list[str]) -> int:
    """Report the build and, after a clean one, write its chapters' times (sspe.bench.book); the exit status."""
    report(result)
    if result.ok and record_times:
        from sspe.bench import book, write_result
        write_result(record_times, book.chapter_times_record(result.executed, result.scale, result.seconds, command))
    return 0 if result.ok else 1


if __name__ == "__main__":
    sys.exit(main())
