"""The tutorials' HTML exports read offline: no remote script, MathJax 3 from a copy beside them, formulas typeset
in Chromium with no host name resolving (lego.experiments.tutorial.export_html, used by the workflow's tutorial job)."""

from __future__ import annotations

import re
import subprocess

import nbformat
import pytest

from lego.experiments.tutorial import MATHJAX_FILE, export_html, vendored_mathjax


@pytest.fixture
def exported(tmp_path):
    nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_markdown_cell("# A page\n\ninline $x^2$ and $$\\frac{a}{b}$$"),
                                         nbformat.v4.new_code_cell("1 + 1")])
    nb.metadata["widgets"] = {"application/vnd.jupyter.widget-state+json": {"state": {}, "version_major": 2,
                                                                           "version_minor": 0}}
    source = tmp_path / "page.ipynb"
    nbformat.write(nb, source)
    return export_html(source)


def test_export_loads_no_remote_script_and_its_mathjax_beside_it(exported):
    html = exported.read_text(encoding="utf-8")
    scripts = re.findall(r"<script[^>]*\ssrc=\"([^\"]*)\"", html)
    assert scripts == [f"mathjax/{MATHJAX_FILE}"], scripts  # no require.js, widget manager or CDN MathJax
    assert not re.search(r"(src|href)=\"(https?:)?//", html), "a remote file is loaded"
    copy = exported.parent / "mathjax" / MATHJAX_FILE
    assert copy.read_bytes() == vendored_mathjax().read_bytes()
    assert "A page" in html and "jp-CodeCell" in html  # the page itself, in the lab look


@pytest.mark.browser
def test_export_typesets_its_formulas_offline(exported, chromium, tmp_path):
    cmd = [chromium, "--headless", "--no-sandbox", "--disable-gpu", "--host-resolver-rules=MAP * ~NOTFOUND",
           f"--user-data-dir={tmp_path / 'profile'}", "--virtual-time-budget=10000", "--dump-dom", exported.as_uri()]
    dom = subprocess.run(cmd, capture_output=True, text=True, timeout=120).stdout
    assert dom.count("<mjx-container") == 2, "the inline and the display formula are typeset with the network off"
