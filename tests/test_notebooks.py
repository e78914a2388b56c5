"""Static checks of every notebook under notebooks/ (tutorials and ablations).

Executing them is the job of nbval: `LEGO_TINY=1 pytest --nbval-lax notebooks/` (see notebooks/README.md).
Here: committed without outputs or execution counts; tutorials open with what the student will learn and end
with what they saw; no class definitions in the ablation notebooks; no `sys.path` tricks or `!pip` anywhere.
"""

from __future__ import annotations

import re
from pathlib import Path

import nbformat
import pytest

ROOT = Path(__file__).resolve().parents[1] / "notebooks"
TUTORIALS = ["01_quickstart", "02_blocks", "03_data", "04_legoformer_m", "05_legoformer_s", "06_inside_the_model"]
NOTEBOOKS = sorted(ROOT.rglob("*.ipynb")) if ROOT.is_dir() else []
NOTEBOOKS = [p for p in NOTEBOOKS if ".ipynb_checkpoints" not in p.parts]

FORBIDDEN = [
    (re.compile(r"\bsys\.path\b"), "sys.path manipulation (the package is installed in editable mode)"),
    (re.compile(r"^\s*[!%]\s*pip\b", re.M), "pip install inside a notebook (dependencies go in pyproject.toml)"),
]
CLASS_AT_LINE_START = re.compile(r"^class ", re.M)


def _code(nb) -> list[str]:
    return [c.source for c in nb.cells if c.cell_type == "code"]


def stored_problems(nb) -> list[str]:
    """What must not be committed: outputs, execution counts, forbidden code."""
    out = []
    for i, cell in enumerate(nb.cells):
        if cell.cell_type != "code":
            continue
        if cell.get("outputs"):
            out.append(f"cell {i}: has outputs (strip them before committing)")
        if cell.get("execution_count") is not None:
            out.append(f"cell {i}: has execution_count {cell.execution_count} (strip it)")
        for pattern, what in FORBIDDEN:
            if pattern.search(cell.source):
                out.append(f"cell {i}: {what}")
    return out


def tutorial_problems(nb) -> list[str]:
    """The tutorial shape: goals first, conclusion last, imports from lego, the LEGO_TINY switch."""
    out = []
    first, last = nb.cells[0], nb.cells[-1]
    if first.cell_type != "markdown" or "what you will learn" not in first.source.lower():
        out.append("first cell: expected a markdown cell with a title and 'What you will learn'")
    if last.cell_type != "markdown" or "what you saw" not in last.source.lower():
        out.append("last cell: expected a markdown cell 'What you saw' (and references)")
    code = "\n".join(_code(nb))
    if not re.search(r"^\s*(from|import) lego\b", code, re.M):
        out.append("no import from the lego package")
    if "is_tiny()" not in code and "LEGO_TINY" not in code:
        out.append("does not read the LEGO_TINY switch (lego.tutorial.is_tiny)")
    return out


def ablation_problems(nb) -> list[str]:
    return [f"cell {i}: defines a class (ablation notebooks define none; put it in the package)"
            for i, c in enumerate(nb.cells) if c.cell_type == "code" and CLASS_AT_LINE_START.search(c.source)]


def _read(path: Path):
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    return nb


def test_every_tutorial_exists():
    missing = [name for name in TUTORIALS if not (ROOT / f"{name}.ipynb").is_file()]
    assert not missing, f"missing tutorials in {ROOT}: {missing}"
    assert (ROOT / "README.md").is_file()


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[str(p.relative_to(ROOT)) for p in NOTEBOOKS])
def test_committed_clean(path):
    assert stored_problems(_read(path)) == []


@pytest.mark.parametrize("name", TUTORIALS)
def test_tutorial_shape(name):
    assert tutorial_problems(_read(ROOT / f"{name}.ipynb")) == []


@pytest.mark.parametrize("path", [p for p in NOTEBOOKS if "ablations" in p.parts] or [None])
def test_ablations_define_no_classes(path):
    if path is None:
        pytest.skip("no ablation notebooks yet")
    assert ablation_problems(_read(path)) == []


def test_readme_lists_every_tutorial():
    text = (ROOT / "README.md").read_text()
    assert [name for name in TUTORIALS if f"{name}.ipynb" not in text] == []


def test_checks_catch_bad_notebooks():
    """The checkers above must fail on the things they guard against."""
    v4 = nbformat.v4
    bad = v4.new_notebook(cells=[
        v4.new_code_cell("import sys\nsys.path.insert(0, '..')", execution_count=3,
                         outputs=[v4.new_output("stream", name="stdout", text="hi\n")]),
        v4.new_code_cell("!pip install torch"),
        v4.new_code_cell("class Helper:\n    pass"),
    ])
    stored = stored_problems(bad)
    assert any("outputs" in p for p in stored) and any("execution_count" in p for p in stored)
    assert any("sys.path" in p for p in stored) and any("pip" in p for p in stored)
    assert len(tutorial_problems(bad)) == 4  # no goals, no conclusion, no lego import, no LEGO_TINY
    assert ablation_problems(bad) == ["cell 2: defines a class (ablation notebooks define none; put it in the package)"]

    good = v4.new_notebook(cells=[
        v4.new_markdown_cell("# T\n**What you will learn**"),
        v4.new_code_cell("from lego.tutorial import is_tiny\nTINY = is_tiny()\n    class Inline: pass"),
        v4.new_markdown_cell("## What you saw"),
    ])
    assert stored_problems(good) == tutorial_problems(good) == ablation_problems(good) == []
