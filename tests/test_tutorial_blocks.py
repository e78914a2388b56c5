"""Static checks of tutorial 2 (notebooks/02_blocks.ipynb) beyond the shape every tutorial has (test_notebooks.py).

Its statements about what blocks can express are asserted inside the notebook (nbval runs it); here: the threshold it
quotes is the one lego.base.config uses, its numbers are measured rather than typed, and the claims issue 24 retracted
(a sphere "stays approximate", "no single outer product is an L", fits that "saturate", a six-block chair) stay out.
"""

from __future__ import annotations

import re
from pathlib import Path

import nbformat

NOTEBOOK = Path(__file__).resolve().parents[1] / "notebooks" / "02_blocks.ipynb"


def _cells(kind: str) -> list[str]:
    nb = nbformat.read(NOTEBOOK, as_version=4)
    return [c.source for c in nb.cells if c.cell_type == kind]


def test_tau_is_lego_configs():
    from lego.base.presets import resolve

    tau = resolve("paper-m").threshold
    stated = {float(v) for v in re.findall(r"(?:\\tau|τ)\s*=\s*(0\.\d+)", "\n".join(_cells("markdown")))}
    assert stated == {tau}, f"02 states tau = {sorted(stated)}; lego.base.config's threshold is {tau}"
    code = "\n".join(_cells("code"))
    assert re.search(r"^TAU = PAPER\.threshold\b", code, re.M), "02 must read tau from lego.base.config, not type it"
    pin = "assert (N, TAU, PAPER.n_queries) == (32, 0.3, 12)"  # the one line that pins the quoted value
    typed = [line for line in code.splitlines() if re.search(r"\b0\.3\b", line) and not line.startswith(pin)]
    assert typed == [], f"02's code types tau instead of using TAU: {typed}"


def test_measured_numbers_are_rendered_not_typed():
    """The fit results are rendered from the measured values with IPython.display.Markdown; the markdown cells
    quote no IoU or MSE."""
    text = "\n".join(_cells("markdown"))
    assert not re.search(r"IoU (?:of |at |reaches |to )?\*?\*?[01]\.\d\d", text), "a typed IoU in 02's markdown"
    assert not re.search(r"MSE (?:of )?0\.\d", text), "a typed MSE in 02's markdown"
    assert "display(Markdown(" in "\n".join(_cells("code"))


def test_retracted_claims_stay_out():
    text = " ".join(" ".join(_cells("markdown")).split()).lower()  # one line, single spaces
    for claim in ("no single outer product is an l", "stay approximate", "stays approximate", "then saturates",
                  "a chair 6", "six: each wall is a slab"):
        assert claim not in text, f"02 repeats a claim issue 24 retracted: {claim!r}"
    for lesson in ("support", "thresholded output", "gappy", "diagonal bar", "mse"):
        assert lesson in text, f"02 no longer teaches {lesson!r}"
