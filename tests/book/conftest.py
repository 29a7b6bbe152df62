"""Fixtures of the book tests.

* ``driver``: ``scripts/build_book.py`` imported as a module (its chapter checks; the offline scan is
  :mod:`tests.book.html`).
* ``quick_book`` (session): the real book built ONCE at the tiny scale (``--quick``) by the driver,
  into a temporary folder so that the source tree stays clean. It holds the driver's exit status and
  output, so a test can show which chapter broke; ``built_html`` is its HTML folder and fails the
  test that asks for it when the build did not succeed.

Builds run inside a network namespace of their own where the machine allows it (``unshare -n``), so a
chapter that tries to download fails the build here. The tiny synthetic benchmark (``data/synth/tiny``, what ``SSPE_QUICK=1 make data`` writes) is handed
to the build as ``SSPE_DATA``; when it is missing it is generated first, if the generator exists.
"""

from __future__ import annotations

import functools
import importlib.util
import os
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
BOOK = REPO / "book"
DRIVER = REPO / "scripts" / "build_book.py"
GENERATOR = REPO / "data_scripts" / "make_synthetic.py"
TINY_DATA = REPO / "data" / "synth" / "tiny"
#: Seconds for the whole quick build; the driver stops it and names the running chapter past this.
BUILD_TIMEOUT_S = 1200
GENERATE_TIMEOUT_S = 900
_IGNORED_PARTS = {"_build", "__pycache__", ".ipynb_checkpoints"}


def load_driver():
    """Import ``scripts/build_book.py`` (not a package) under the name ``build_book``."""
    spec = importlib.util.spec_from_file_location("build_book", DRIVER)
    module = importlib.util.module_from_spec(spec)
    sys.modules["build_book"] = module  # dataclasses look their module up while the file executes
    spec.loader.exec_module(module)
    return module


@functools.lru_cache(maxsize=1)
def offline_prefix() -> tuple[str, ...]:
    """A command prefix that runs its command without network (a fresh network namespace with only
    the loopback up, which the Jupyter kernels talk over), or () where namespaces are not allowed."""
    ip = shutil.which("ip") or "/usr/sbin/ip"
    if shutil.which("unshare") is None or not Path(ip).is_file():
        return ()
    for unshare in (("unshare", "-n"), ("unshare", "-r", "-n")):
        prefix = (*unshare, "sh", "-c", f'{ip} link set lo up && exec "$@"', "sh")
        try:
            if subprocess.run([*prefix, "true"], capture_output=True, timeout=10).returncode == 0:
                return prefix
        except subprocess.TimeoutExpired:
            return ()
    return ()


def run_driver(book: Path, output: Path, *, timeout_s: float, data: Path | None = None,
               extra: tuple[str, ...] = ()) -> subprocess.CompletedProcess:
    """Run the driver at the tiny scale as ``make book`` would, without network where the machine
    allows it (so no chapter can download anything), ``extra`` added to its arguments; its output
    is in ``.stdout``."""
    env = dict(os.environ)
    env.pop("SSPE_DATA", None)
    if data is not None:
        env["SSPE_DATA"] = str(data)
    command = [*offline_prefix(), sys.executable, str(DRIVER), "--book", str(book), "--output", str(output), "--quick",
               "--timeout", str(timeout_s), *extra]
    try:
        return subprocess.run(command, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                              text=True, timeout=timeout_s + 120)
    except subprocess.TimeoutExpired as exc:
        pytest.fail(f"the book driver did not stop within {timeout_s + 120:.0f} s; output:\n{exc.output}")


def source_files(book: Path) -> set[str]:
    """Files of the book's source tree (build outputs and caches left out)."""
    return {p.relative_to(book).as_posix() for p in book.rglob("*")
            if p.is_file() and not _IGNORED_PARTS.intersection(p.relative_to(book).parts)}


@dataclass(frozen=True)
class BuiltBook:
    """The quick build of the real book.

    Attributes:
        process: the driver's completed process (``returncode``, ``stdout`` with stderr merged).
        html_dir: ``<output>/_build/html``.
        chapters: the driver's ``Chapter`` list for ``book/_toc.yml``.
        new_source_files: files that appeared in ``book/`` during the build (should be none).
        times_path: where the build was asked to record its chapters' times (``--record-times``).
    """

    process: subprocess.CompletedProcess
    html_dir: Path
    chapters: list
    new_source_files: set[str]
    times_path: Path

    @property
    def failure(self) -> str:
        return f"the quick book build failed (exit {self.process.returncode}); driver output:\n{self.process.stdout}"


@pytest.fixture(scope="session")
def driver():
    return load_driver()


@pytest.fixture(scope="session")
def tiny_benchmark() -> Path | None:
    """``data/synth/tiny`` when it is (or can be made) complete, else None (pages needing it fail)."""
    if (TINY_DATA / ".complete").is_file():
        return TINY_DATA
    if not GENERATOR.is_file():
        return None
    command = [sys.executable, str(GENERATOR), "--preset", "tiny", "--out", str(TINY_DATA)]
    try:
        done = subprocess.run(command, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                              timeout=GENERATE_TIMEOUT_S)
    except subprocess.TimeoutExpired as exc:
        pytest.fail(f"generating the tiny benchmark took over {GENERATE_TIMEOUT_S} s:\n{exc.output}")
    if done.returncode != 0 or not (TINY_DATA / ".complete").is_file():
        pytest.fail(f"`{' '.join(command)}` failed (exit {done.returncode}):\n{done.stdout}")
    return TINY_DATA


@pytest.fixture(scope="session")
def quick_book(tmp_path_factory, driver, tiny_benchmark) -> BuiltBook:
    output = tmp_path_factory.mktemp("quick_book")
    before = source_files(BOOK)
    times = output / "chapter_times.json"
    process = run_driver(BOOK, output, timeout_s=BUILD_TIMEOUT_S, data=tiny_benchmark,
                         extra=("--record-times", str(times)))
    return BuiltBook(process=process, html_dir=output / "_build" / "html", chapters=driver.read_chapters(BOOK),
                     new_source_files=source_files(BOOK) - before, times_path=times)


@pytest.fixture(scope="session")
def built_html(quick_book) -> Path:
    if quick_book.process.returncode != 0:
        pytest.fail(quick_book.failure)
    return quick_book.html_dir
