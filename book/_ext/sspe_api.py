"""The API reference of the book: one directive per module, driven by the module's ``__all__``.

``{sspe-api} sspe.metrics`` (in a MyST page) expands to what one would write by hand with
:mod:`sphinx.ext.autodoc` and :mod:`sphinx.ext.autosummary`, so that the page cannot drift from the
code::

    .. automodule:: sspe.metrics          (the module's docstring)
    .. autosummary::                      (a table: every name of __all__ with its summary line)
    .. autofunction:: sspe.metrics.add    (then each name, in the order of __all__:
    .. autoclass:: ...                     autofunction, autoclass with its documented members
    .. py:data:: ...                       or autoexception; a constant as py:data)

A constant is described by its ``#:`` comment, read from the module that assigns it (a module that
re-exports it has none; autodoc would show the docstring of its type, ``dict``, instead), and a
value too long to read in a signature (a table, a dict of presets) is left out. The directive
refuses a module that cannot be imported or has no ``__all__``.

Cross-references in docstrings to a part of :mod:`sspe` that the reference does not document (a
private helper module, a submodule left out) render as code without a link, so that nitpicky mode
(``-n``) accepts them; a short name is looked up in the module whose docstring holds it (where its
author meant it), which differs from the documented module for a re-exported name. A reference to a
name that does not exist in :mod:`sspe` still warns.
"""

from __future__ import annotations

import importlib
import inspect
import re
import sys

from docutils import nodes
from docutils.parsers.rst.states import RSTState
from docutils.statemachine import StringList
from sphinx.pycode import ModuleAnalyzer
from sphinx.errors import PycodeError
from sphinx.util.docutils import SphinxDirective, switch_source_input

#: Longest ``repr`` of a constant that is shown as its value; longer ones get ``:no-value:``.
MAX_VALUE_CHARS = 60
#: The package whose undocumented parts may be referred to (rendered unlinked).
PACKAGE = "sspe"


def public_names(module_name: str) -> list[str]:
    """The names of ``module_name.__all__``, in their order.

    Raises:
        ValueError: the module does not import, has no ``__all__``, or lists a name it lacks.
    """
    if not isinstance(module_name, str) or not module_name.strip():
        raise ValueError(f"expected a module name such as 'sspe.metrics', got {module_name!r}")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise ValueError(f"cannot import {module_name!r}: {exc}") from exc
    names = getattr(module, "__all__", None)
    if not names:
        raise ValueError(f"{module_name} has no __all__: list its public names there to document it")
    missing = [name for name in names if not hasattr(module, name)]
    if missing:
        raise ValueError(f"{module_name}.__all__ lists names the module lacks: {', '.join(missing)}")
    return list(names)


def _directive_of(obj) -> str:
    if inspect.isclass(obj):
        return "autoexception" if issubclass(obj, BaseException) else "autoclass"
    if inspect.isroutine(obj) or callable(obj) and not inspect.ismodule(obj):
        return "autofunction"
    return "py:data"


def constant_comment(module_name: str, name: str) -> list[str]:
    """The ``#:`` comment of the constant ``module_name.name``, from the module that assigns it:
    ``module_name`` itself or, for a re-export, the module of :data:`PACKAGE` that binds the same
    object under the same name with a comment. Empty when no module comments it."""
    obj = getattr(importlib.import_module(module_name), name)
    others = sorted(m for m in list(sys.modules) if m.startswith(PACKAGE + ".") and m != module_name)
    for candidate in [module_name, *others]:
        module = sys.modules.get(candidate)
        if module is None or getattr(module, name, None) is not obj:
            continue
        try:
            comments = ModuleAnalyzer.for_module(candidate).find_attr_docs()
        except PycodeError:
            continue
        if ("", name) in comments:
            return [line.rstrip() for line in comments[("", name)]]
    return []


def module_rst(module_name: str) -> list[str]:
    """The reStructuredText that documents ``module_name`` (see the module docstring)."""
    names = public_names(module_name)
    module = importlib.import_module(module_name)
    lines = [f".. automodule:: {module_name}", "", f".. currentmodule:: {module_name}", "",
             ".. autosummary::", "   :nosignatures:", ""]
    lines += [f"   {name}" for name in names]
    lines.append("")
    for name in names:
        obj = getattr(module, name)
        directive = _directive_of(obj)
        # py:data takes its module from currentmodule; the auto* directives get the full name
        lines.append(f".. {directive}:: {name if directive == 'py:data' else f'{module_name}.{name}'}")
        if directive in ("autoclass", "autoexception"):
            lines.append("   :members:")
        elif directive == "py:data":
            value = repr(obj)
            if len(value) <= MAX_VALUE_CHARS:
                lines.append(f"   :value: {value}")
            lines.append("")
            lines += [f"   {line}" if line else "" for line in constant_comment(module_name, name)]
        lines.append("")
    return lines


class ApiModule(SphinxDirective):
    """``{sspe-api} <module>``: the module's docstring, a summary table and each public name."""

    required_arguments = 1
    has_content = False

    def run(self) -> list[nodes.Node]:
        try:
            lines = module_rst(self.arguments[0])
        except ValueError as exc:
            raise self.error(f"sspe-api: {exc}") from None
        if not isinstance(self.state, RSTState):
            # In a MyST page the nested content is read as Markdown: hand it to the reST parser,
            # which autodoc needs for the docstrings too.
            lines = ["```{eval-rst}", *lines, "```"]
        source = self.get_source_info()[0]
        content = StringList(lines, source=f"{source} (sspe-api {self.arguments[0]})")
        container = nodes.container()
        with switch_source_input(self.state, content):
            self.state.nested_parse(content, 0, container)
        return container.children


def _importable(target: str, module: str | None) -> bool:
    """Whether ``target`` (dotted, maybe relative to ``module``) names an object of :data:`PACKAGE`."""
    name = f"{module}.{target}" if module else target
    if name != PACKAGE and not name.startswith(PACKAGE + "."):
        return False
    parts = name.split(".")
    for cut in range(len(parts), 0, -1):  # the longest importable module, then attributes
        try:
            obj = importlib.import_module(".".join(parts[:cut]))
        except ImportError:
            continue
        for attr in parts[cut:]:
            if not hasattr(obj, attr):
                return False
            obj = getattr(obj, attr)
        return True
    return False


def _constant_docstring(app, what, name, obj, options, lines):
    """A constant's docstring is its ``#:`` comment (:func:`constant_comment`), as written: neither
    the docstring of its type (``dict``) nor napoleon's reading of the first line as ``type: text``.
    Runs after napoleon; the autosummary tables read the same."""
    if what != "data" or "." not in name or not name.startswith(PACKAGE + "."):
        return
    module_name, attr = name.rsplit(".", 1)
    module = sys.modules.get(module_name)
    if module is None or not hasattr(module, attr):
        return
    lines[:] = constant_comment(module_name, attr)


_DOCSTRING_OF = re.compile(r"docstring of ([\w.]+)")


def _contexts(node) -> list[str]:
    """Where a short target may live: the current module, then the object whose docstring holds the
    reference and each of its parents (``sspe.config.core.parse_overrides`` -> ``sspe.config.core``)."""
    contexts = [node.get("py:module")] if node.get("py:module") else []
    owner = _DOCSTRING_OF.search(str(node.source or ""))
    if owner:
        parts = owner.group(1).split(".")
        contexts += [".".join(parts[:cut]) for cut in range(len(parts), 0, -1)]
    return contexts


def _unlinked_package_reference(app, env, node, contnode):
    """A ``py`` reference to an existing but undocumented part of :data:`PACKAGE`: plain code."""
    if node.get("refdomain") != "py":
        return None
    target = str(node.get("reftarget", "")).lstrip(".~")
    if target and any(_importable(target, context) for context in [None, *_contexts(node)]):
        return contnode
    return None


def setup(app):
    app.setup_extension("sphinx.ext.autodoc")
    app.setup_extension("sphinx.ext.autosummary")
    app.add_directive("sspe-api", ApiModule)
    app.connect("autodoc-process-docstring", _constant_docstring, priority=900)
    # after the Python domain's own resolution (and intersphinx, were it loaded): only what failed
    app.connect("missing-reference", _unlinked_package_reference, priority=900)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
