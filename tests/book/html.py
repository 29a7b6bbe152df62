"""The built pages as a tree (one HTML parser for the book tests) and the static offline check.

:func:`parse_html` builds a small DOM with the standard library's parser (Chromium's ``--dump-dom``
output and Sphinx's pages are well formed). :func:`offline_problems` scans every built page for what
it asks the browser to load (scripts, stylesheets, images, fonts and other media, frames, ``url()``
in inline and linked CSS, URLs in inline scripts; links in text, ``<a href>``, are fine) and reports
each load from another host and each local file that is missing.
"""

from __future__ import annotations

import re
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote, urlsplit

_VOID = {"area", "base", "br", "col", "embed", "hr", "img", "input", "link", "meta", "param", "source",
         "track", "wbr"}


class Node:
    """An element: ``tag``, ``attrs``, ``children`` (nodes and strings)."""

    def __init__(self, tag: str, attrs: dict, parent: Node | None):
        self.tag, self.attrs, self.parent = tag, attrs, parent
        self.children: list = []

    @property
    def classes(self) -> set[str]:
        return set((self.attrs.get("class") or "").split())

    def iter(self, tag: str | None = None):
        if tag is None or self.tag == tag:
            yield self
        for child in self.children:
            if isinstance(child, Node):
                yield from child.iter(tag)

    def find(self, tag: str) -> Node | None:
        return next(self.iter(tag), None)

    def text(self, hidden: set[str] = frozenset()) -> str:
        parts = []
        for child in self.children:
            if isinstance(child, str):
                parts.append(child)
            elif child.tag not in hidden:
                parts.append(child.text(hidden))
        return "".join(parts)


class _TreeBuilder(HTMLParser):
    def __init__(self):
        super().__init__(convert_charrefs=True)
        self.root = self.current = Node("#document", {}, None)

    def handle_starttag(self, tag, attrs):
        node = Node(tag, dict(attrs), self.current)
        self.current.children.append(node)
        if tag not in _VOID:
            self.current = node

    def handle_startendtag(self, tag, attrs):
        self.current.children.append(Node(tag, dict(attrs), self.current))

    def handle_endtag(self, tag):
        node = self.current
        while node is not None and node.tag != tag:
            node = node.parent
        if node is not None and node.parent is not None:
            self.current = node.parent

    def handle_data(self, data):
        self.current.children.append(data)


def parse_html(text: str) -> Node:
    builder = _TreeBuilder()
    builder.feed(text)
    builder.close()
    return builder.root


# --------------------------------------------------------------------------------------------------
# The offline check

_NON_LOADING_RELS = {"canonical", "alternate", "author", "license", "help", "search", "index", "next", "prev"}
_LOAD_ATTRS = {
    "script": ("src",), "img": ("src", "srcset"), "source": ("src", "srcset"), "iframe": ("src",),
    "video": ("src", "poster"), "audio": ("src",), "track": ("src",), "embed": ("src",),
    "object": ("data",), "image": ("href", "xlink:href"), "use": ("href", "xlink:href"), "input": ("src",),
}
_CSS_URL = re.compile(r"""url\(\s*['"]?([^'")\s]+)|@import\s+(?:url\()?\s*['"]([^'"]+)""")
_TEXT_URL = re.compile(r"""(?:https?|wss?)://[^\s'"<>)]+""")
_NAMESPACE_HOSTS = ("www.w3.org",)
# Folders of the build that hold assets, not pages (the themes copy template macros into _static).
_NOT_PAGES = {"_static", "_sources", "_images", "reports"}


def _is_remote(url: str) -> bool:
    url = url.strip()
    return url.startswith("//") or urlsplit(url).scheme.lower() in {"http", "https", "ftp", "ws", "wss"}


def _is_local_file(url: str) -> bool:
    url = url.strip()
    return bool(url) and not url.startswith("#") and not _is_remote(url) and not urlsplit(url).scheme


def _page_loads(root: Node) -> tuple[list[tuple[str, str]], list[tuple[str, str]]]:
    """``(loads, inline)``: (description, url) of what the page loads, (tag, text) of its
    ``<script>`` and ``<style>`` bodies."""
    loads, inline = [], []
    for node in root.iter():
        tag, attr = node.tag, {k.lower(): (v or "") for k, v in node.attrs.items()}
        if tag == "link" and attr.get("href"):
            rels = set(attr.get("rel", "").lower().split())
            if not rels or not rels <= _NON_LOADING_RELS:
                loads.append((f"<link rel={attr.get('rel', '')!r}>", attr["href"]))
        for name in _LOAD_ATTRS.get(tag, ()):
            value = attr.get(name, "")
            urls = [part.split()[0] for part in value.split(",") if part.strip()] if name == "srcset" else [value]
            loads.extend((f"<{tag} {name}>", url) for url in urls if url)
        if "style" in attr:
            loads.extend((f"<{tag} style>", m.group(1) or m.group(2)) for m in _CSS_URL.finditer(attr["style"]))
        if tag in ("script", "style"):
            inline.append((tag, node.text()))
    return loads, inline


def _css_loads(css: Path, seen: set[Path]) -> list[tuple[str, str, Path]]:
    """``(description, url, base)`` of what a local stylesheet loads, following local ``@import``."""
    if css in seen or not css.is_file():
        return []
    seen.add(css)
    found = []
    for match in _CSS_URL.finditer(css.read_text(encoding="utf8", errors="replace")):
        url = match.group(1) or match.group(2)
        if url.startswith("data:"):
            continue
        found.append((f"url() in {css.name}", url, css.parent))
        if match.group(2) and _is_local_file(url):
            found.extend(_css_loads((css.parent / unquote(urlsplit(url).path)).resolve(), seen))
    return found


def offline_problems(html_dir: Path) -> list[str]:
    """One line per load from another host or missing local file of the built pages (sorted; empty
    when the book is self-contained)."""
    html_dir = Path(html_dir)
    if not html_dir.is_dir():
        raise FileNotFoundError(f"expected a built HTML folder at {html_dir}")
    problems, css_seen = [], set()
    for page in sorted(html_dir.rglob("*.html")):
        rel = page.relative_to(html_dir).as_posix()
        if rel.split("/")[0] in _NOT_PAGES:
            continue
        page_loads, inline = _page_loads(parse_html(page.read_text(encoding="utf8", errors="replace")))
        loads = [(what, url, page.parent) for what, url in page_loads]
        for tag, text in inline:
            if tag == "style":
                loads.extend(("<style> url()", m.group(1) or m.group(2), page.parent) for m in _CSS_URL.finditer(text))
            else:
                for url in _TEXT_URL.findall(text):
                    if urlsplit(url).hostname not in _NAMESPACE_HOSTS:
                        problems.append(f"{rel}: inline <script> names an outside host: {url}")
        for what, url, base in list(loads):
            if what.startswith("<link") and _is_local_file(url) and urlsplit(url).path.endswith(".css"):
                loads.extend(_css_loads((base / unquote(urlsplit(url).path)).resolve(), css_seen))
        for what, url, base in loads:
            if _is_remote(url):
                problems.append(f"{rel}: {what} loads from an outside host: {url}")
            elif _is_local_file(url):
                target = (base / unquote(urlsplit(url).path)).resolve()
                if not target.exists():
                    problems.append(f"{rel}: {what} loads a missing file: {url}")
    return sorted(set(problems))
