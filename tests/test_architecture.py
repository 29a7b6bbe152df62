"""The rules of ARCHITECTURE.md, checked on the code: the layers (read from ARCHITECTURE.md's own
diagram, so that the document and the check cannot drift apart), file sizes, the one atomic-write
helper, the one reader of the scale switch, plots only in ``sspe.viz``, and no subprocess in the
chapters."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "sspe"
MAX_LINES = 450


def _modules() -> dict[str, Path]:
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = path.relative_to(ROOT).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = path
    return out


def _layers() -> list[tuple[str, list[str]]]:
    """The layer diagram of ARCHITECTURE.md: [(layer, [module prefixes])], top layer first."""
    text = (ROOT / "ARCHITECTURE.md").read_text()
    block = re.search(r"## Layers.*?```\n(.*?)```", text, re.S)
    assert block, "ARCHITECTURE.md has no layer diagram (a ``` block under '## Layers')"
    layers: list[tuple[str, list[str]]] = []
    for line in block.group(1).splitlines():
        if not line.strip():
            continue
        if not line.startswith(" "):
            name, line = line.split(maxsplit=1)
            layers.append((name, []))
        line = re.sub(r"\([^)]*\)", "", line)  # drop the parenthesised descriptions
        layers[-1][1].extend(re.findall(r"\bsspe(?:\.\w+)+", line))
    return layers


def _layer_of(module: str, layers) -> int | None:
    best = None
    for index, (_, prefixes) in enumerate(layers):
        for prefix in prefixes:
            if module == prefix or module.startswith(prefix + "."):
                if best is None or len(prefix) > best[1]:
                    best = (index, len(prefix))
    return None if best is None else best[0]


def _imported(node: ast.AST) -> list[str]:
    """The modules one import statement imports (``from sspe import viz``: ``sspe.viz``)."""
    if isinstance(node, ast.Import):
        return [alias.name for alias in node.names]
    if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
        return [f"sspe.{a.name}" for a in node.names] if node.module == "sspe" else [node.module]
    return []


def _top_level_imports(path: Path) -> list[str]:
    """Modules of ``sspe`` imported at module level (not in functions, not under TYPE_CHECKING)."""
    names = [n for node in ast.parse(path.read_text()).body for n in _imported(node)]
    return [n for n in names if n == "sspe" or n.startswith("sspe.")]


def test_the_layer_diagram_is_read():
    layers = _layers()
    assert [name for name, _ in layers][:2] == ["foundations", "geometry"]
    assert "sspe.scale" in layers[0][1] and "sspe.viz" in layers[-1][1]


def test_every_module_belongs_to_a_layer():
    layers = _layers()
    missing = [m for m in _modules() if m != "sspe" and _layer_of(m, layers) is None]
    assert not missing, f"modules in no layer of ARCHITECTURE.md: {missing}"


def test_modules_import_only_from_their_layer_or_above():
    layers = _layers()
    wrong = []
    for module, path in _modules().items():
        own = _layer_of(module, layers)
        for imported in _top_level_imports(path):
            other = _layer_of(imported, layers)
            if own is not None and other is not None and other > own:
                wrong.append(f"{module} ({layers[own][0]}) imports {imported} ({layers[other][0]})")
    assert not wrong, "imports that point down the layers:\n" + "\n".join(wrong)


def test_the_layer_check_catches_a_wrong_import(tmp_path):
    path = tmp_path / "mod.py"
    path.write_text("import os\nfrom sspe import viz\nfrom sspe.experiments.common import digest\n"
                    "def f():\n    import sspe.train\n")
    assert _top_level_imports(path) == ["sspe.viz", "sspe.experiments.common"]
    layers = _layers()
    assert _layer_of("sspe.experiments.common", layers) > _layer_of("sspe.config.core", layers)


@pytest.mark.parametrize("folder", ["sspe", "scripts"])
def test_no_file_is_over_the_line_limit(folder):
    long = {str(p.relative_to(ROOT)): n for p in sorted((ROOT / folder).rglob("*.py"))
            if (n := len(p.read_text().splitlines())) > MAX_LINES}
    assert not long, f"files over {MAX_LINES} lines: {long}"


def _calls(path: Path, dotted: str) -> int:
    owner, attr = dotted.split(".")
    return sum(isinstance(node, ast.Attribute) and node.attr == attr and isinstance(node.value, ast.Name)
               and node.value.id == owner for node in ast.walk(ast.parse(path.read_text())))


def test_atomic_replace_lives_in_one_module():
    allowed = {"sspe/atomic.py", "sspe/data/download.py"}  # the download keeps resumable .part files
    users = {str(p.relative_to(ROOT)) for p in _modules().values() if _calls(p, "os.replace")}
    assert "sspe/atomic.py" in users
    assert users <= allowed, f"os.replace outside the atomic-write helper: {sorted(users - allowed)}"


def test_only_the_scale_switch_reads_the_environment():
    readers = set()
    for module, path in _modules().items():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Constant) and node.value in ("SSPE_QUICK", "SSPE_DATA"):
                readers.add(module)
    assert readers == {"sspe.scale"}


def test_only_viz_imports_viz():
    importers = {m for m, p in _modules().items() if not m.startswith("sspe.viz")
                 and any(i == "sspe.viz" or i.startswith("sspe.viz.") for i in _imports_anywhere(p))}
    assert not importers, f"modules outside sspe.viz that import it: {sorted(importers)}"


def _imports_anywhere(path: Path) -> list[str]:
    return [n for node in ast.walk(ast.parse(path.read_text())) for n in _imported(node)]


def test_chapters_start_no_subprocess():
    chapters = sorted((ROOT / "book").glob("*.md"))
    assert chapters
    offending = [p.name for p in chapters if re.search(r"\bsubprocess\b|^\s*!(?!\[)", p.read_text(), re.M)]
    assert not offending, f"chapters that run shell commands: {offending}"


def test_every_command_line_reports_errors_through_cli():
    """Each ``main`` in the package hands its work to :func:`sspe.cli.main` or :func:`sspe.cli.run`
    (one error path: ``PROG: error: MESSAGE``, exit 2), but the suite dispatcher of sspe.bench."""
    plain = []
    for module, path in _modules().items():
        for node in ast.parse(path.read_text()).body:
            if isinstance(node, ast.FunctionDef) and node.name == "main" and module not in ("sspe.cli", "sspe.bench.__main__"):
                calls = {f"{n.value.id}.{n.attr}" for n in ast.walk(node)
                         if isinstance(n, ast.Attribute) and isinstance(n.value, ast.Name)}
                if not calls & {"cli.main", "cli.run"}:
                    plain.append(module)
    assert not plain, f"command lines outside sspe.cli's error path: {plain}"


def test_the_slow_lists_name_tests_that_exist():
    """tests/conftest.py's SLOW_MODULES and SLOW_TESTS must not go stale: each names a test file
    (or folder) and, for a test, a function of that file."""
    from tests.conftest import SLOW_MODULES, SLOW_TESTS

    for name in SLOW_MODULES:
        assert (ROOT / name).exists(), name
    for node in SLOW_TESTS:
        path, _, func = node.partition("::")
        assert f"def {func}(" in (ROOT / path).read_text(), node
