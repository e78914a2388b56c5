"""The documentation site as a reader gets it: built by Sphinx into a temporary folder, every internal link checked,
and pages opened in headless Chromium with every image on them checked loaded.

The build is `make docs`'s (docs/conf.py over the repository root; myst-nb renders the executed tutorials with their
stored outputs and executes none) with `-W --keep-going`, so any Sphinx warning (a missing page, image or heading
anchor in the Markdown) fails it. What Sphinx does not check is checked on the HTML it wrote: every `href` and `src`
that is not a URL must name a file of the site, and a `#fragment` an id in that file (raw HTML in a page, a notebook's
HTML outputs and the theme's own links included); in Chromium (from scripts/ensure-chromium.sh, as in
test_viz_browser.py; skipped, saying why, only where it cannot provide one) each checked page's images must have
loaded (`naturalWidth > 0`), reported by a small script added to a copy of the page. The browser resolves no host
name: the site's own files are what is checked (the tutorials' MathJax and widget scripts come from a CDN and are
left out).

The site reads offline: no built page loads a script from another host (MathJax 3 is copied into the build by
`sphinx-mathjax-offline`, myst-nb's widget scripts are off), and in Chromium, with no host name resolving, the
formulas of a page are typeset (MathJax's `mjx-container` elements in the DOM).
"""

from __future__ import annotations

import html
import json
import re
import subprocess
import sys
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote, urlsplit

import pytest

ROOT = Path(__file__).resolve().parents[1]
# page -> (a text it must show, the least number of images on it)
PAGES = {
    "docs/index.html": ("LegoFormer, reproduced and taught in notebooks", 0),
    "README.html": ("Where to go next", 2),
    "docs/results.html": ("Which findings of the paper reproduce", 5),
    "results/tutorials/01_quickstart.html": ("Quick start", 2),
}
LINK_ATTRS = {("a", "href"), ("link", "href"), ("img", "src"), ("script", "src"), ("source", "src"),
              ("iframe", "src"), ("image", "href"), ("use", "href")}


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    for module in ("sphinx", "myst_nb", "pydata_sphinx_theme"):
        pytest.importorskip(module, reason=f"{module} is not installed (it is in the dev extra: pip install -e '.[dev]')")
    tmp = tmp_path_factory.mktemp("docs")
    out = tmp / "html"
    cmd = [sys.executable, "-m", "sphinx", "-b", "html", "-c", str(ROOT / "docs"), "-d", str(tmp / "doctrees"),
           "-W", "--keep-going", "-q", str(ROOT), str(out)]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, f"sphinx-build failed (exit {res.returncode}):\n{res.stderr[-6000:]}"
    return out


class _Links(HTMLParser):
    """The link targets and the ids of one HTML file."""

    def __init__(self) -> None:
        super().__init__(convert_charrefs=True)
        self.links: list[tuple[str, str]] = []  # (tag, target)
        self.ids: set[str] = set()

    def handle_starttag(self, tag, attrs):
        for name, value in attrs:
            if value is None:
                continue
            if name == "id" or (tag == "a" and name == "name"):
                self.ids.add(value)
            if (tag, name) in LINK_ATTRS or (tag, name) == ("use", "xlink:href"):
                self.links.append((tag, value))


def _parse(page: Path) -> _Links:
    parser = _Links()
    parser.feed(page.read_text(encoding="utf-8"))
    return parser


def _is_external(target: str) -> bool:
    return bool(re.match(r"^[a-zA-Z][a-zA-Z0-9+.-]*:", target)) or target.startswith("//")


def test_every_internal_link_names_a_file_of_the_site(site):
    # the pages (not the theme's files under _static/, which include an HTML template of its own)
    pages = sorted(p for p in site.rglob("*.html") if p.relative_to(site).parts[0] != "_static")
    assert len(pages) >= 20, f"only {len(pages)} pages built"
    parsed = {p: _parse(p) for p in pages}
    broken = []
    checked = 0
    for page, links in parsed.items():
        for tag, target in links.links:
            if not target or _is_external(target):
                continue
            parts = urlsplit(target)
            path = page if not parts.path else (page.parent / unquote(parts.path)).resolve()
            checked += 1
            where = f"{page.relative_to(site)}: <{tag}> {target}"
            if not path.is_file():
                broken.append(f"{where} (no file {path})")
                continue
            fragment = unquote(parts.fragment)
            if fragment and path.suffix == ".html":
                ids = parsed[path].ids if path in parsed else _parse(path).ids
                if fragment not in ids:
                    broken.append(f"{where} (no id {fragment!r} in {path.name})")
    assert checked > 500, f"only {checked} internal links found"
    assert not broken, f"{len(broken)} broken internal links:\n" + "\n".join(broken[:40])
    # the tutorials are pages of the site, with their stored outputs
    tutorials = sorted(site.glob("results/tutorials/0*.html"))
    assert [p.stem[:2] for p in tutorials] == ["01", "02", "03", "04", "05", "06", "07"]


def test_no_page_loads_a_remote_script_and_mathjax_is_served_from_the_site(site):
    pages = sorted(p for p in site.rglob("*.html") if p.relative_to(site).parts[0] != "_static")
    remote, mathjax = [], set()
    for page in pages:
        for tag, target in _parse(page).links:
            if tag == "script" and _is_external(target):
                remote.append(f"{page.relative_to(site)}: {target}")
            if tag == "script" and "mathjax" in target.lower():
                mathjax.add((page.parent / unquote(urlsplit(target).path)).resolve())
    assert not remote, f"{len(remote)} remote scripts (the site must read offline):\n" + "\n".join(remote[:20])
    assert mathjax, "no page loads MathJax: the formulas would show as raw TeX"
    assert mathjax == {(site / "_static" / "mathjax" / "tex-chtml.js").resolve()}, mathjax
    assert (site / "_static" / "mathjax" / "tex-chtml.js").stat().st_size > 100_000  # the real file, not a stub


# added before </body> of a copy of the page: after the load event (every eager image fetched or failed), one
# element lists each image, its URL and whether it decoded
REPORT = """<script>
window.addEventListener("load", () => {
  const imgs = Array.from(document.images).map(i => ({src: i.getAttribute("src"), ok: i.complete && i.naturalWidth > 0}));
  const report = document.createElement("div");
  report.id = "lego-image-report";
  report.textContent = JSON.stringify({text: document.body.innerText.length, imgs: imgs});
  document.body.appendChild(report);
});
</script>
"""


def _images_in_browser(chromium: str, page: Path, profile: Path) -> dict:
    """Open a copy of page (beside it, so its relative links hold) in headless Chromium; returns the report."""
    source = page.read_text(encoding="utf-8")
    assert "</body>" in source, f"{page}: no </body>"
    copy = page.with_name(page.stem + ".image-check.html")
    copy.write_text(re.sub(r'\sloading="lazy"', "", source).replace("</body>", REPORT + "</body>"), encoding="utf-8")
    try:
        res = subprocess.run(_chromium_cmd(chromium, profile, copy), capture_output=True, text=True, timeout=120)
    finally:
        copy.unlink()
    found = re.search(r'<div id="lego-image-report"[^>]*>(.*?)</div>', res.stdout, re.S)
    assert found, f"{page.name}: no image report in the DOM (exit {res.returncode}): {res.stderr[-2000:]}"
    report = json.loads(html.unescape(found.group(1)))
    report["math"] = res.stdout.count("<mjx-container")  # formulas MathJax typeset (the DOM after the time budget)
    return report


def _chromium_cmd(chromium: str, profile: Path, page: Path) -> list[str]:
    # no name resolves: the pages' CDN scripts (MathJax, the widget manager) fail at once instead of waiting on a
    # network that may drop packets, so the check is of the site alone and the same everywhere
    return [chromium, "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
            "--host-resolver-rules=MAP * ~NOTFOUND", "--disable-component-update", "--disable-sync", "--no-first-run",
            "--disable-extensions", "--mute-audio", f"--user-data-dir={profile}", "--virtual-time-budget=10000",
            "--window-size=1280,2000", "--dump-dom", page.as_uri()]


@pytest.mark.browser
def test_pages_load_in_chromium_with_every_image(site, chromium, tmp_path):
    for name, (text, min_images) in PAGES.items():
        page = site / name
        assert page.is_file(), f"{name} was not built"
        report = _images_in_browser(chromium, page, tmp_path / "chromium-profile")
        assert report["text"] > 500, f"{name}: the page shows almost no text ({report['text']} characters)"
        assert text in page.read_text(encoding="utf-8"), f"{name}: {text!r} missing"
        in_html = len(re.findall(r"<img\b", page.read_text(encoding="utf-8")))
        assert len(report["imgs"]) >= max(min_images, in_html), f"{name}: {len(report['imgs'])} images in the DOM"
        failed = [i["src"] for i in report["imgs"] if not i["ok"]]
        assert not failed, f"{name}: {len(failed)} of {len(report['imgs'])} images did not load: {failed}"
        if 'class="math' in page.read_text(encoding="utf-8"):  # the page has formulas: offline, they are typeset
            assert report["math"] > 0, f"{name}: its formulas were not typeset with the network off"
