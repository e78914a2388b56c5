"""Static checks of every notebook under notebooks/ (tutorials and ablations).

Executing them is the job of nbval: `LEGO_TINY=1 pytest --nbval-lax notebooks/` (see notebooks/README.md).
Here: committed without outputs or execution counts; tutorials open with what the student will learn, end with
exercises (collapsed solutions) and what they saw; no class definitions in the ablation notebooks; no `sys.path`
tricks or `!pip` anywhere. And the statements of fact a tutorial makes with a number (the F-score threshold, the
paper's numbers, step counts, the authors) are checked against their one source: lego.compute.metrics, the transcribed
paper tables, the presets.
"""

from __future__ import annotations

import re
from importlib.resources import files
from pathlib import Path

import nbformat
import pytest

ROOT = Path(__file__).resolve().parents[1] / "notebooks"
TUTORIALS = ["01_quickstart", "02_blocks", "03_data", "04_legoformer_m", "05_legoformer_s", "06_inside_the_model",
             "07_the_authors_model"]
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
        out.append("does not read the LEGO_TINY switch (lego.experiments.tutorial.is_tiny)")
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
        v4.new_code_cell("from lego.experiments.tutorial import is_tiny\nTINY = is_tiny()\n    class Inline: pass"),
        v4.new_markdown_cell("## What you saw"),
    ])
    assert stored_problems(good) == tutorial_problems(good) == ablation_problems(good) == []


# ------------------------------------------------------------------------------------------ exercises
EXERCISE = re.compile(r"\*\*Exercise (\d+)\.\*\*")


def is_solution(cell) -> bool:
    """A collapsed check cell: tagged `solution`, its source hidden in JupyterLab."""
    return (cell.cell_type == "code" and "solution" in cell.metadata.get("tags", [])
            and cell.metadata.get("jupyter", {}).get("source_hidden") is True)


def exercise_problems(nb) -> list[str]:
    """2-4 numbered exercises after an "## Exercises" heading, each followed by a collapsed check cell and a
    folded explanation (<details>) before the next exercise."""
    heads = [i for i, c in enumerate(nb.cells) if c.cell_type == "markdown" and re.search(r"^## Exercises", c.source, re.M)]
    if len(heads) != 1:
        return [f"expected one '## Exercises' section, found {len(heads)}"]
    found = [(i, int(m)) for i, c in enumerate(nb.cells) if c.cell_type == "markdown"
             for m in EXERCISE.findall(c.source)]
    out = []
    numbers = [n for _, n in found]
    if not 2 <= len(numbers) <= 4 or numbers != list(range(1, len(numbers) + 1)):
        out.append(f"expected exercises numbered 1..n with 2 <= n <= 4, found {numbers}")
    if found and found[0][0] < heads[0]:
        out.append("an exercise comes before the '## Exercises' heading")
    for n, (i, number) in enumerate(found):
        end = found[n + 1][0] if n + 1 < len(found) else len(nb.cells)
        after = nb.cells[i + 1:end + 1]
        if not any(is_solution(c) for c in after):
            out.append(f"exercise {number}: no check cell tagged 'solution' with hidden source after it")
        if not any(c.cell_type == "markdown" and "<details>" in c.source and "</details>" in c.source for c in after):
            out.append(f"exercise {number}: no folded explanation (<details>...</details>) after its check")
    return out


@pytest.mark.parametrize("name", TUTORIALS)
def test_tutorial_ends_with_exercises(name):
    assert exercise_problems(_read(ROOT / f"{name}.ipynb")) == []


def test_exercise_check_catches_missing_solutions():
    v4 = nbformat.v4
    hidden = lambda: v4.new_code_cell("print(1)", metadata={"tags": ["solution"], "jupyter": {"source_hidden": True}})  # noqa: E731
    good = v4.new_notebook(cells=[
        v4.new_markdown_cell("## Exercises\n\n**Exercise 1.** a"), hidden(),
        v4.new_markdown_cell("<details>why</details>\n\n**Exercise 2.** b"), hidden(),
        v4.new_markdown_cell("<details>why</details>"),
    ])
    assert exercise_problems(good) == []
    bad = v4.new_notebook(cells=[v4.new_markdown_cell("## Exercises\n\n**Exercise 1.** a"), v4.new_code_cell("print(1)")])
    problems = exercise_problems(bad)
    assert any("numbered" in p for p in problems) and any("hidden source" in p for p in problems)
    assert any("<details>" in p for p in problems)


# ------------------------------------------------------------------------------------------ stated facts
def _markdown(name: str) -> str:
    return "\n".join(c.source for c in _read(ROOT / f"{name}.ipynb").cells if c.cell_type == "markdown")


def test_fscore_threshold_stated_as_lego_metrics_uses_it():
    """The F-score threshold is 0.01 of the unit cube (about a third of a 32^3 voxel), not '1% of the object size'."""
    from lego.compute.metrics import FSCORE_THRESHOLD

    stated = {}
    for name in TUTORIALS:
        text = _markdown(name)
        assert "of the object size" not in text, f"{name}: the F-score threshold is not relative to the object size"
        stated[name] = [float(v) for v in re.findall(r"within (?:a distance of )?\**(0\.\d+)\** of", text)]
    assert stated["01_quickstart"] and stated["04_legoformer_m"], f"01 and 04 must state the threshold: {stated}"
    assert {v for vs in stated.values() for v in vs} == {FSCORE_THRESHOLD}, stated
    voxel = FSCORE_THRESHOLD * 33  # the grid of 32 + 2 padding voxels spans the unit cube in 33 voxel widths
    assert 0.3 < voxel < 0.35 and "a third of a voxel" in _markdown("04_legoformer_m")


def _paper_row(setting: str) -> dict:
    import pandas as pd

    table = pd.read_csv(files("lego") / "experiments" / "paper_tables" / "training_view_counts.csv")
    rows = table[table["setting"] == setting]
    return {(m, int(v)): float(x) for m, v, x in zip(rows["metric"], rows["views"], rows["value"])}


def test_04_compares_with_the_papers_model_trained_on_as_many_views():
    """04 trains on cfg.train_views views; the paper numbers it quotes must be that row of the training-view table."""
    from lego.base.presets import resolve

    train_views = resolve("small").train_views
    row = _paper_row(f"train_views={train_views}")
    text = _markdown("04_legoformer_m")
    m = re.search(r"IoU\s+([0-9.]+) at 1 view,? (?:to )?([0-9.]+) at 4 and ([0-9.]+) at 20\s+\(F-score ([0-9.]+), "
                  r"([0-9.]+), ([0-9.]+)", text)
    assert m, "04 should quote the paper's row as 'IoU a at 1 view to b at 4 and c at 20 (F-score d, e, f'"
    quoted = [float(v) for v in m.groups()]
    expected = [row[("iou", 1)], row[("iou", 4)], row[("iou", 20)],
                row[("fscore", 1)], row[("fscore", 4)], row[("fscore", 20)]]
    assert quoted == expected, f"04 quotes {quoted}; the paper's train_views={train_views} row says {expected}"
    code = "\n".join(_code(_read(ROOT / "04_legoformer_m.ipynb")))
    assert 'f"train_views={cfg.train_views}"' in code, "04's table must pick the paper's row from the model's config"


def test_readme_step_counts_are_the_notebooks():
    from lego.base.presets import resolve

    rows = {name: line for line in (ROOT / "README.md").read_text().splitlines()
            for name in TUTORIALS if line.startswith(f"| [{name}.ipynb]")}
    for name, preset in (("04_legoformer_m", "small"), ("05_legoformer_s", "small-s")):
        assert f"`{preset}`, {resolve(preset).max_steps:,} steps" in rows[name], rows[name]
    code = "\n".join(_code(_read(ROOT / "01_quickstart.ipynb")))
    m = re.search(r"MAX_STEPS\s*=\s*\d+\s+if\s+TINY\s+else\s+([\d_]+)", code)
    if m:
        assert f"{int(m.group(1)):,} steps" in rows["01_quickstart"], rows["01_quickstart"]
    assert "a few minutes" not in rows["01_quickstart"]


def test_tutorials_name_all_four_authors():
    for name in TUTORIALS:
        text = _markdown(name)
        for cite in re.findall(r"F\. Yagubbayli[^*]*\*", text) + re.findall(r"Yagubbayli[^()]*\(?[^)]*2021", text):
            assert all(a in cite for a in ("Wang", "Tonioni", "Tombari")), f"{name}: {cite!r}"
        assert "Yagubbayli et al" not in text, f"{name}: name the four authors"


def test_03_says_where_each_augmentation_comes_from():
    from lego.base.presets import resolve

    text = _markdown("03_data")
    assert "Pix2Vox" in text and "public" in text
    assert not re.search(r"paper's pipeline \(§4\.1\)", text)
    assert resolve("small").augment is False and "augment=False" in text


def test_step_counts_in_04_and_05_are_the_presets():
    from lego.base.presets import resolve

    small, small_s = resolve("small").max_steps, resolve("small-s").max_steps
    assert f"{small:,} steps" in _markdown("04_legoformer_m")
    text = _markdown("05_legoformer_s")
    assert f"`small-s` preset for {small_s:,}" in text and f"`small`'s {small:,}" in text, "05: stale step counts"


@pytest.mark.parametrize("overrides", [{}, {"share_layers": True}, {"n_queries": 6}], ids=["small", "shared", "6q"])
def test_04_inline_legoformer_is_the_package_beyond_tiny(overrides):
    """nbval checks 04's 50-line LegoFormer on `tiny`; here its cells run against `small` (wider, 8^3 patches),
    ALBERT-style sharing and another query count: same volume, loss and optimiser step as lego.model."""
    import copy

    import torch
    import torch.nn.functional as F
    from einops import rearrange

    from lego.base.presets import resolve
    from lego.compute.losses import mse_loss
    from lego.model import build_model

    cells = {c.get("id"): c.source for c in _read(ROOT / "04_legoformer_m.ipynb").cells}
    cfg = resolve("small", overrides)
    torch.manual_seed(0)
    fresh = build_model(cfg).eval()
    target = (torch.rand(32, 32, 32) > 0.8).float()
    scope = dict(torch=torch, F=F, rearrange=rearrange, copy=copy, mse_loss=mse_loss, cfg=cfg, fresh=fresh,
                 images=torch.randn(1, 3, 3, cfg.image_size, cfg.image_size), test_set=[{"volume": target}])
    exec(cells["cell-b1"], scope)  # the inline model, checked with assert_close inside the cell
    exec(cells["cell-b3"], scope)  # the loss and one optimiser step, checked likewise
