"""The built (tiny-scale) book as a reader sees it, in headless Chromium kept off the network.

Every chapter is opened with ``--dump-dom`` after 10 s of virtual time, so MathJax has typeset it, and
checked: each math element holds MathJax output and no raw TeX is left in the visible text, no TeX
error boxes, every figure the page shows is a valid image file in the build, every Markdown table of
the source is a table in the page, and the page asked no outside host for anything (Chromium's net
log records each request, including those that scripts make). The index and the results chapter are
also photographed (``<build>/_build/screenshots/*.png``) and the pictures must not be blank. The
static check of every built page for loads from outside hosts runs without Chromium.

Chromium is Debian's ``/usr/bin/chromium`` (``scripts/setup_system.sh`` installs it); the tests that
need it skip when it is absent. It runs inside ``unshare -n`` (no network at all) where possible.
"""

from __future__ import annotations

import html as html_lib
import json
import re
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import unquote, urlsplit
from xml.etree import ElementTree

import numpy as np
import pytest
from PIL import Image

from .conftest import BOOK, load_driver
from .html import Node, offline_problems, parse_html

CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync", "--no-first-run", "--hide-scrollbars"]
VIRTUAL_TIME_MS = 10000
CHROMIUM_TIMEOUT_S = 120
SCREEN = (1280, 2000)
RAW_TEX = re.compile(r"\$\$|\\begin\{|\\end\{|\\\[|\\\]|\\\(|\\\)|\$[^$\n]*\\[A-Za-z]+[^$\n]*\$")
MD_TABLE_RULE = re.compile(r"^\s*\|?\s*:?-{3,}:?\s*(?:\|\s*:?-{3,}:?\s*)+\|?\s*$", re.M)
CODE_FENCE = re.compile(r"^(`{3,}|~{3,}).*?^\1\s*$", re.M | re.S)
# Measures, once the page has settled (MathJax typeset), whether it scrolls sideways and every table
# that does not fit its column: the text column (the article's content box), or the wider one of a
# cell tagged full-width. Writes the result as JSON into <body data-layout>.
LAYOUT_SCRIPT = """<script>
window.addEventListener("load", function () { setTimeout(function () {
  var de = document.documentElement, article = document.querySelector("article.bd-article") || document.body;
  var out = {page_width: de.scrollWidth, view_width: de.clientWidth, tables: []};
  document.querySelectorAll("table").forEach(function (t) {
    var col = t.closest("div.cell.tag_full-width, div.cell.tag_full_width") || article;
    var c = col.getBoundingClientRect(), cs = getComputedStyle(col), r = t.getBoundingClientRect();
    var right = c.right - parseFloat(cs.paddingRight), width = right - c.left - parseFloat(cs.paddingLeft);
    if (r.width > width + 1 || r.right > right + 1) {
      var cap = t.querySelector("caption");
      out.tables.push({width: Math.round(r.width), column: Math.round(width),
                       title: (cap ? cap.textContent : t.textContent).trim().slice(0, 80)});
    }
  });
  document.body.setAttribute("data-layout", JSON.stringify(out));
}, 4000); });
</script>"""
HIDDEN = {"head", "script", "style", "pre", "code", "textarea", "noscript", "template", "svg", "mjx-container"}


def _toc_pages() -> list[str]:
    try:
        return [c.docname for c in load_driver().read_chapters(BOOK)]
    except (FileNotFoundError, ValueError):  # reported by test_book_build; check what can be checked
        return ["index"]


PAGES = _toc_pages()
SCREENSHOT_PAGES = ["index"] + [name for name in PAGES if "results" in name.rsplit("/", 1)[-1]]


# --------------------------------------------------------------------------------------------------
# Chromium


@dataclass
class ChromiumRun:
    stdout: str
    outside_requests: list[str]


class Chromium:
    """Runs headless Chromium once per call with a fresh profile and a net log."""

    def __init__(self, binary: str, prefix: list[str]):
        self.binary, self.prefix = binary, prefix

    def run(self, page: Path, work: Path, *extra: str) -> ChromiumRun:
        work.mkdir(parents=True, exist_ok=True)
        netlog = work / "netlog.json"
        command = [*self.prefix, self.binary, *CHROMIUM_FLAGS, f"--user-data-dir={work / 'profile'}",
                   f"--log-net-log={netlog}", f"--virtual-time-budget={VIRTUAL_TIME_MS}", *extra, page.as_uri()]
        try:
            done = subprocess.run(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                  timeout=CHROMIUM_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            pytest.fail(f"chromium did not finish {page.name} within {CHROMIUM_TIMEOUT_S} s: {' '.join(command)}")
        if done.returncode != 0:
            pytest.fail(f"chromium exited {done.returncode} on {page.name}:\n{done.stderr[-3000:]}")
        return ChromiumRun(done.stdout, page_requests(netlog))

    def layout(self, page: Path, work: Path) -> dict:
        """The page's layout at :data:`SCREEN` width, measured in the browser (:data:`LAYOUT_SCRIPT`)
        on a copy of the page beside it (so that its relative links hold), removed afterwards."""
        probe = page.with_name(page.stem + ".layout-probe.html")
        probe.write_text(page.read_text(encoding="utf8").replace("</body>", LAYOUT_SCRIPT + "</body>"), encoding="utf8")
        try:
            run = self.run(probe, work, "--dump-dom", f"--window-size={SCREEN[0]},{SCREEN[1]}")
        finally:
            probe.unlink()
        found = re.search(r'data-layout="([^"]*)"', run.stdout)
        assert found, f"the layout probe did not run on {page.name}"
        return json.loads(html_lib.unescape(found.group(1)))

    def dump_dom(self, page: Path, work: Path) -> tuple[Node, ChromiumRun]:
        run = self.run(page, work, "--dump-dom")
        assert "<html" in run.stdout, f"chromium printed no DOM for {page.name}"
        return parse_html(run.stdout), run


def page_requests(netlog: Path) -> list[str]:
    """URLs that the page (not the browser's own services) asked the network for, from a net log."""
    text = netlog.read_text(encoding="utf8", errors="replace")
    try:
        log = json.loads(text)
    except json.JSONDecodeError:  # a log cut short: close its event list
        log = json.loads(text.rstrip().rstrip(",") + "]}")
    start_job = log["constants"]["logEventTypes"]["URL_REQUEST_START_JOB"]
    urls = []
    for event in log.get("events", []):
        params = event.get("params") or {}
        if event.get("type") != start_job or "url" not in params:
            continue
        from_page = "file://" in params.get("network_isolation_key", "") or params.get("initiator") == "null"
        if from_page and urlsplit(params["url"]).scheme in {"http", "https", "ws", "wss", "ftp"}:
            urls.append(params["url"])
    return urls


@pytest.fixture(scope="session")
def chromium() -> Chromium:
    binary = next((b for b in ("/usr/bin/chromium", shutil.which("chromium"), shutil.which("chromium-browser"))
                   if b and Path(b).is_file()), None)
    if binary is None:
        pytest.skip("headless chromium is not installed (scripts/setup_system.sh installs Debian's chromium)")
    for prefix in (["unshare", "-n"], ["unshare", "-r", "-n"]):
        if shutil.which("unshare") is None:
            break
        try:
            if subprocess.run([*prefix, "true"], capture_output=True, timeout=10).returncode == 0:
                return Chromium(binary, prefix)
        except subprocess.TimeoutExpired:
            break
    return Chromium(binary, [])  # no network namespace here: the net log still catches any request


# --------------------------------------------------------------------------------------------------
# Checks of one page


def _image_problem(path: Path) -> str | None:
    if not path.is_file():
        return "missing"
    if path.suffix.lower() == ".svg":
        try:
            ok = ElementTree.parse(path).getroot().tag.endswith("svg")
        except ElementTree.ParseError as exc:
            return f"not valid SVG ({exc})"
        return None if ok else "not an SVG document"
    try:
        with Image.open(path) as image:
            image.verify()
            width, height = image.size
    except Exception as exc:  # PIL raises many types for broken files
        return f"not a valid image ({exc})"
    return None if width > 0 and height > 0 else f"empty image {width} x {height}"


def expected_tables(source: Path) -> int:
    """Markdown tables (and list-table directives) in a chapter's source, code fences left out."""
    text = CODE_FENCE.sub("", source.read_text(encoding="utf8"))
    return len(MD_TABLE_RULE.findall(text)) + text.count("{list-table}")


def page_problems(docname: str, html_dir: Path, dom: Node, requests: list[str]) -> list[str]:
    """Everything wrong with a rendered page (empty when it reads as intended)."""
    problems = [f"the page asked an outside host for {url}" for url in requests]
    page = html_dir / f"{docname}.html"
    static = parse_html(page.read_text(encoding="utf8"))

    math_static = [n for n in static.iter() if "math" in n.classes]
    math_dom = [n for n in dom.iter() if "math" in n.classes]
    if len(math_dom) != len(math_static):
        problems.append(f"{len(math_static)} math elements in the built page, {len(math_dom)} after rendering")
    for node in math_dom:
        if node.find("mjx-container") is None:
            problems.append(f"math not typeset by MathJax: {node.text().strip()[:80]!r}")
    for node in dom.iter("mjx-merror"):
        problems.append(f"MathJax error: {node.text().strip()[:80]!r}")
    body = dom.find("body") or dom
    visible = body.text(HIDDEN)
    for match in RAW_TEX.finditer(visible):
        around = visible[max(0, match.start() - 40): match.end() + 40].replace("\n", " ")
        problems.append(f"raw TeX left in the visible text: ...{around}...")

    images = [n.attrs.get("src", "") for n in static.iter("img")]
    rendered = [n.attrs.get("src", "") for n in dom.iter("img")]
    if sorted(images) != sorted(rendered):
        problems.append(f"images differ between the built page {images} and the rendered one {rendered}")
    for src in images:
        if src.startswith("data:") or urlsplit(src).scheme:
            continue
        problem = _image_problem((page.parent / unquote(urlsplit(src).path)).resolve())
        if problem:
            problems.append(f"figure {src}: {problem}")

    source = next((BOOK / f"{docname}{s}" for s in (".md", ".ipynb") if (BOOK / f"{docname}{s}").is_file()), None)
    wanted = expected_tables(source) if source is not None else 0
    tables = sum(1 for _ in dom.iter("table"))
    if tables < wanted:
        problems.append(f"the source has {wanted} table(s), the page shows {tables}")
    if "results" in docname.rsplit("/", 1)[-1]:
        if tables == 0:
            problems.append("the results chapter shows no table")
        if not images:
            problems.append("the results chapter shows no figure")
    return problems


def layout_problems(docname: str, layout: dict) -> list[str]:
    """A page that scrolls sideways, and each table wider than its column (:data:`LAYOUT_SCRIPT`)."""
    problems = []
    if layout["page_width"] > layout["view_width"]:
        problems.append(f"{docname}: the page scrolls sideways at {SCREEN[0]} px "
                        f"({layout['page_width']} px of content in {layout['view_width']} px)")
    for t in layout["tables"]:
        problems.append(f"{docname}: table {t['title']!r} is {t['width']} px wide in a {t['column']} px column")
    return problems


# --------------------------------------------------------------------------------------------------
# Tests


def test_no_page_loads_from_an_outside_host(built_html):
    problems = offline_problems(built_html)
    assert problems == [], "built pages load from outside hosts or miss files:\n" + "\n".join(problems)


def test_offline_check_catches_remote_and_missing_loads(tmp_path):
    (tmp_path / "_static").mkdir()
    (tmp_path / "_static" / "ok.css").write_text("body { background: url('ok.png') }")
    (tmp_path / "_static" / "ok.png").write_bytes(b"png")
    (tmp_path / "_static" / "fonts.css").write_text("@import url('https://fonts.example.org/a.css');\n"
                                                    "i { background: url(data:image/png;base64,AAAA) }")
    (tmp_path / "clean.html").write_text(
        '<html><head><link rel="stylesheet" href="_static/ok.css"><script>var ns = "http://www.w3.org/2000/svg";'
        '</script></head><body><a href="https://arxiv.org/abs/2011.11078">the paper</a>'
        '<img src="_static/ok.png"></body></html>')
    (tmp_path / "bad.html").write_text(
        '<html><head><script src="https://cdn.example.org/x.js"></script>'
        '<link rel="stylesheet" href="_static/fonts.css"><link rel="canonical" href="https://book.example.org/">'
        '<script>const URL = "https://unpkg.com/thebe";</script></head>'
        '<body><img srcset="a.png 1x, //img.example.org/b.png 2x"><img src="_images/missing.png">'
        '<div style="background: url(https://bg.example.org/c.png)"></div></body></html>')
    problems = offline_problems(tmp_path)
    assert problems == sorted([
        "bad.html: <script src> loads from an outside host: https://cdn.example.org/x.js",
        "bad.html: url() in fonts.css loads from an outside host: https://fonts.example.org/a.css",
        "bad.html: inline <script> names an outside host: https://unpkg.com/thebe",
        "bad.html: <img srcset> loads a missing file: a.png",
        "bad.html: <img srcset> loads from an outside host: //img.example.org/b.png",
        "bad.html: <img src> loads a missing file: _images/missing.png",
        "bad.html: <div style> loads from an outside host: https://bg.example.org/c.png",
    ]), "\n".join(problems)


@pytest.mark.browser
def test_net_log_catches_requests_of_a_page(chromium, tmp_path):
    if not chromium.prefix:
        pytest.skip("no network namespace (unshare -n) here: not sending test requests out")
    page = tmp_path / "remote.html"
    page.write_text('<html><body><img src="https://img.example.invalid/a.png">'
                    '<script>fetch("https://api.example.invalid/b")</script>hello</body></html>')
    run = chromium.run(page, tmp_path / "run", "--dump-dom")
    assert sorted(run.outside_requests) == ["https://api.example.invalid/b", "https://img.example.invalid/a.png"]


@pytest.mark.browser
def test_page_checks_catch_untypeset_math_and_missing_figures(chromium, built_html, tmp_path):
    """The checks fail on a page whose math MathJax never saw and whose figure is gone."""
    html_dir = tmp_path / "html"
    shutil.copytree(built_html, html_dir)
    index = html_dir / "index.html"
    text = index.read_text()
    text = re.sub(r'<script[^>]*src="_static/mathjax/[^"]*"[^>]*></script>', "", text)
    index.write_text(text)
    for png in (html_dir / "_images").glob("*.png"):
        png.write_bytes(b"not a png")
    dom, run = chromium.dump_dom(index, tmp_path / "run")
    problems = "\n".join(page_problems("index", html_dir, dom, run.outside_requests))
    assert "math not typeset by MathJax" in problems and "raw TeX left in the visible text" in problems, problems
    assert "not a valid image" in problems, problems


@pytest.mark.browser
@pytest.mark.parametrize("docname", PAGES)
def test_page_renders_offline(chromium, built_html, docname, tmp_path):
    page = built_html / f"{docname}.html"
    assert page.is_file(), f"chapter {docname} was not built"
    dom, run = chromium.dump_dom(page, tmp_path)
    problems = page_problems(docname, built_html, dom, run.outside_requests)
    assert problems == [], f"{docname}:\n  " + "\n  ".join(problems)


@pytest.mark.browser
def test_layout_check_catches_a_wide_table_and_a_page_that_scrolls_sideways(chromium, tmp_path):
    cells = "".join(f"<td>column{i}</td>" for i in range(60))
    page = tmp_path / "wide.html"
    page.write_text('<html><body style="margin:0"><article class="bd-article" style="width:600px;padding:0 20px">'
                    '<table><caption>narrow</caption><tr><td>1</td><td>2</td></tr></table>'
                    f'<div style="overflow-x:auto"><table><caption>wide one</caption><tr>{cells}</tr></table></div>'
                    '</article><div style="width:3000px">a strip wider than the window</div></body></html>')
    problems = layout_problems("wide", chromium.layout(page, tmp_path / "run"))
    assert len(problems) == 2, problems
    assert "scrolls sideways" in problems[0] and "'wide one'" in problems[1] and "in a 600 px column" in problems[1]
    assert not page.with_name("wide.layout-probe.html").exists()


@pytest.mark.browser
@pytest.mark.parametrize("docname", PAGES)
def test_page_fits_the_window_and_its_tables_fit_the_column(chromium, built_html, docname, tmp_path):
    problems = layout_problems(docname, chromium.layout(built_html / f"{docname}.html", tmp_path))
    assert problems == [], "\n".join(problems)


@pytest.mark.browser
@pytest.mark.parametrize("docname", SCREENSHOT_PAGES)
def test_screenshot_is_not_blank(chromium, built_html, docname, tmp_path):
    shot = built_html.parent / "screenshots" / f"{docname.replace('/', '__')}.png"
    shot.parent.mkdir(exist_ok=True)
    run = chromium.run(built_html / f"{docname}.html", tmp_path, f"--screenshot={shot}",
                       f"--window-size={SCREEN[0]},{SCREEN[1]}")
    assert run.outside_requests == [], run.outside_requests
    assert _image_problem(shot) is None, f"screenshot {shot}: {_image_problem(shot)}"
    with Image.open(shot) as image:
        assert image.size == SCREEN, f"screenshot {shot} is {image.size}, expected {SCREEN}"
        gray = np.asarray(image.convert("L"), dtype=np.float64)
    ink = gray < 160  # text, formulas, plot lines
    inked_rows = ink.any(axis=1).mean()
    assert ink.mean() > 0.003 and inked_rows > 0.2, (
        f"screenshot {shot} looks blank: {ink.mean():.2%} dark pixels in {inked_rows:.0%} of the rows")
