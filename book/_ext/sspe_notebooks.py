"""Each chapter of the book as a Jupyter notebook to download: a Sphinx extension of the book's build.

For every page whose source is a MyST notebook (a ``.md`` file with ``{code-cell}`` cells), the HTML
build writes ``_notebooks/<page>.ipynb`` (the same cells, without outputs, converted by jupytext) and
puts a download link at the top of the page. A notebook runs where its chapter runs, in the
repository's ``book/`` folder: the chapters read ``results/`` and ``models/`` relative to it.
"""

from __future__ import annotations

from html import escape
from pathlib import Path

import jupytext

from sspe.atomic import atomic_write_text

FOLDER = "_notebooks"
CODE_CELL = "```{code-cell}"


def notebook_source(srcdir: str | Path, pagename: str) -> Path | None:
    """The MyST notebook source of a page, or None for a page without code cells."""
    path = Path(srcdir) / f"{pagename}.md"
    if not path.is_file() or CODE_CELL not in path.read_text(encoding="utf8"):
        return None
    return path


def write_notebook(source: Path, target: Path) -> None:
    """The notebook of ``source`` (no outputs) written to ``target`` atomically."""
    notebook = jupytext.read(source, fmt="md:myst")
    atomic_write_text(target, jupytext.writes(notebook, fmt="ipynb"), parents=True)


def _page_context(app, pagename, templatename, context, doctree):
    if app.builder.format != "html" or doctree is None:
        return
    source = notebook_source(app.srcdir, pagename)
    if source is None:
        return
    write_notebook(source, Path(app.outdir) / FOLDER / f"{pagename}.ipynb")
    href = "../" * pagename.count("/") + f"{FOLDER}/{pagename}.ipynb"
    link = (f'<p class="sspe-notebook-download"><a href="{escape(href)}" download>Download this chapter as a '
            f"Jupyter notebook</a> (<code>{escape(Path(href).name)}</code>; run it in the repository's "
            "<code>book/</code> folder).</p>")
    context["body"] = link + context.get("body", "")


def setup(app):
    app.connect("html-page-context", _page_context)
    return {"version": "1.0", "parallel_read_safe": True, "parallel_write_safe": True}
