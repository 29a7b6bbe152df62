"""Each chapter as a downloadable Jupyter notebook (``book/_ext/sspe_notebooks.py``): the page links
to it, it holds the chapter's code cells, and a downloaded notebook runs with ``jupyter nbconvert
--execute`` in the project's environment where a chapter runs (the repository's ``book/`` folder)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys

import nbformat

from .conftest import BOOK, TINY_DATA
from .html import parse_html

#: The chapter the execution test runs (one of the quickest at the tiny scale).
EXECUTED = "09_speed"
NBCONVERT_TIMEOUT_S = 600


def _code_cells(text: str) -> int:
    return sum(1 for line in text.splitlines() if line.startswith("```{code-cell}"))


def test_every_chapter_links_a_notebook_with_its_code_cells(built_html, quick_book):
    chapters = [c.docname for c in quick_book.chapters if c.is_notebook]
    assert len(chapters) >= 10
    for name in chapters:
        page = parse_html((built_html / f"{name}.html").read_text(encoding="utf8"))
        links = [a.attrs.get("href") for a in page.iter("a") if "download" in a.attrs]
        assert f"_notebooks/{name}.ipynb" in links, f"{name}.html has no notebook download link ({links})"
        notebook = nbformat.read(built_html / "_notebooks" / f"{name}.ipynb", as_version=4)
        nbformat.validate(notebook)
        code = [c for c in notebook.cells if c.cell_type == "code"]
        assert len(code) == _code_cells((BOOK / f"{name}.md").read_text(encoding="utf8")) > 0, name
        assert not any(c.outputs for c in code), f"{name}.ipynb carries outputs"
        assert notebook.metadata["kernelspec"]["name"] == "python3"


def test_a_downloaded_notebook_executes_with_nbconvert(built_html, tmp_path):
    # where a reader runs it: a folder with the chapter's results/ and models/ beside the notebook
    for folder in ("results", "models"):
        (tmp_path / folder).symlink_to(BOOK / folder, target_is_directory=True)
    notebook = tmp_path / f"{EXECUTED}.ipynb"
    shutil.copy(built_html / "_notebooks" / notebook.name, notebook)
    env = {**os.environ, "SSPE_QUICK": "1", "SSPE_DATA": str(TINY_DATA), "OMP_NUM_THREADS": "1"}
    command = [sys.executable, "-m", "jupyter", "nbconvert", "--to", "notebook", "--execute", "--output",
               "executed.ipynb", f"--ExecutePreprocessor.timeout={NBCONVERT_TIMEOUT_S}", str(notebook)]
    done = subprocess.run(command, cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=NBCONVERT_TIMEOUT_S + 60)
    assert done.returncode == 0, f"{' '.join(command)} failed:\n{done.stderr[-3000:]}"
    executed = nbformat.read(tmp_path / "executed.ipynb", as_version=4)
    code = [c for c in executed.cells if c.cell_type == "code"]
    assert code and all(c.execution_count for c in code), "not every cell ran"
    assert not [o for c in code for o in c.outputs if o.output_type == "error"]


def test_notebook_source_and_writer(tmp_path):
    sys.path.insert(0, str(BOOK / "_ext"))
    try:
        import sspe_notebooks
    finally:
        sys.path.remove(str(BOOK / "_ext"))
    source = tmp_path / "page.md"
    source.write_text((BOOK / "index.md").read_text(encoding="utf8"), encoding="utf8")
    assert sspe_notebooks.notebook_source(tmp_path, "page") == source
    (tmp_path / "plain.md").write_text("# No code here\n", encoding="utf8")
    assert sspe_notebooks.notebook_source(tmp_path, "plain") is None
    sspe_notebooks.write_notebook(source, tmp_path / "out" / "page.ipynb")
    nbformat.validate(nbformat.read(tmp_path / "out" / "page.ipynb", as_version=4))
