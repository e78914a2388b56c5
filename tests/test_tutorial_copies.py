"""The executed copies in results/tutorials/ were made from the notebooks as they are: every cell of each copy has
the source of the same cell of notebooks/<name>.ipynb (code and markdown), in the same order; the one cell papermill
adds (tagged `injected-parameters`) is skipped. A copy made from older sources fails here until `make tables`
executes the tutorials again (`python -m lego job tutorial NAME --out results/tutorials`)."""

from __future__ import annotations

from pathlib import Path

import nbformat
import pytest

ROOT = Path(__file__).resolve().parents[1]
TUTORIALS = sorted(p.stem for p in (ROOT / "notebooks").glob("[0-9][0-9]_*.ipynb"))
COPIES = ROOT / "results" / "tutorials"


def cell_sources(nb) -> list[tuple[str, str]]:
    """(cell type, source) of every cell but papermill's injected parameters."""
    return [(c.cell_type, c.source) for c in nb.cells if "injected-parameters" not in c.metadata.get("tags", [])]


def differences(source_nb, executed_nb) -> list[str]:
    """Where the executed copy's cells differ from the source notebook's (empty when made from these sources)."""
    want, have = cell_sources(source_nb), cell_sources(executed_nb)
    out = []
    for i, (w, h) in enumerate(zip(want, have)):
        if w != h:
            first = next((j for j, (a, b) in enumerate(zip(w[1], h[1])) if a != b), min(len(w[1]), len(h[1])))
            out.append(f"cell {i} ({w[0]}): the copy has {h[0]} {h[1][max(0, first - 30):first + 40]!r}, the notebook "
                       f"{w[1][max(0, first - 30):first + 40]!r}")
    if len(want) != len(have):
        out.append(f"the notebook has {len(want)} cells, the copy {len(have)}")
    return out


@pytest.mark.parametrize("name", TUTORIALS)
def test_executed_copy_was_made_from_this_notebook(name):
    copy = COPIES / f"{name}.ipynb"
    if not copy.is_file():
        pytest.skip(f"{copy} not made yet (make tables executes the tutorials)")
    problems = differences(nbformat.read(ROOT / "notebooks" / f"{name}.ipynb", as_version=4),
                           nbformat.read(copy, as_version=4))
    assert not problems, (f"{copy} was made from other sources than notebooks/{name}.ipynb (regenerate it: "
                          f"python -m lego job tutorial {name} --out results/tutorials): " + "; ".join(problems[:3]))


def test_the_check_sees_a_changed_cell_and_skips_the_injected_parameters():
    v4 = nbformat.v4
    source = v4.new_notebook(cells=[v4.new_markdown_cell("# T\nIoU 0.5"), v4.new_code_cell("STEPS = 10")])
    source.cells[1].metadata["tags"] = ["parameters"]
    injected = v4.new_code_cell("STEPS = 20")
    injected.metadata["tags"] = ["injected-parameters"]
    executed = v4.new_notebook(cells=[*source.cells, injected])
    executed.cells[1].outputs = [v4.new_output("stream", name="stdout", text="hi\n")]  # outputs do not matter
    assert differences(source, executed) == []
    stale = v4.new_notebook(cells=[v4.new_markdown_cell("# T\nIoU 0.4"), *source.cells[1:], injected])
    assert len(differences(source, stale)) == 1 and "cell 0 (markdown)" in differences(source, stale)[0]
    shorter = v4.new_notebook(cells=source.cells[:1])
    assert differences(source, shorter) == ["the notebook has 2 cells, the copy 1"]


@pytest.mark.parametrize("name", TUTORIALS)
def test_executed_copy_names_no_path_of_the_machine_that_made_it(name):
    copy = COPIES / f"{name}.ipynb"
    if not copy.is_file():
        pytest.skip(f"{copy.name}: not executed yet")
    papermill = nbformat.read(copy, as_version=4).metadata.get("papermill", {})
    assert [p for p in (papermill.get("input_path"), papermill.get("output_path")) if p and Path(p).is_absolute()] == []


def test_record_digest_makes_papermills_paths_relative_to_the_root(tmp_path):
    import json

    from lego.experiments import outputs

    nb = tmp_path / "results" / "t.ipynb"
    nb.parent.mkdir()
    nb.write_text(json.dumps({"cells": [], "metadata": {"papermill": {
        "input_path": str(tmp_path / "notebooks" / "t.ipynb"), "output_path": str(nb), "other": "/elsewhere/x"}},
        "nbformat": 4, "nbformat_minor": 5}))
    outputs.record_digest(nb, "abc", tmp_path)
    meta = json.loads(nb.read_text())["metadata"]
    assert meta[outputs.DIGEST_KEY] == "abc"
    assert meta["papermill"] == {"input_path": "notebooks/t.ipynb", "output_path": "results/t.ipynb",
                                 "other": "/elsewhere/x"}


@pytest.mark.parametrize("name", TUTORIALS)
def test_executed_copy_carries_the_digest_of_what_it_loads_now(name):
    """A fresh clone's `make tables` executes no tutorial again: each committed copy records the digest of its
    inputs as they are (its notebook, the weights it loads, the data's format version), which the workflow checks
    (lego.experiments.outputs.tutorial_problem)."""
    import json

    from lego.experiments import outputs
    from lego.experiments.graph import tutorial_digest

    copy = COPIES / f"{name}.ipynb"
    if not copy.is_file():
        pytest.skip(f"{copy.name}: not executed yet")
    recorded = json.loads(copy.read_text()).get("metadata", {}).get(outputs.DIGEST_KEY)
    assert recorded == tutorial_digest(name), (
        f"{copy} was executed from other inputs ({recorded}, now {tutorial_digest(name)}): "
        f"python -m lego tutorials --out results/tutorials --only {name[:2]}")
    assert outputs.tutorial_problem(copy, tutorial_digest(name)) is None


def test_summary_is_made_from_the_committed_copies():
    import json

    from lego.experiments.tutorial import tutorial_summary

    summary = COPIES / "summary.json"
    if not summary.is_file():
        pytest.skip("no summary.json yet")
    assert json.loads(summary.read_text()) == tutorial_summary(COPIES), (
        "results/tutorials/summary.json is not the copies' own record: "
        'python -c "from lego.experiments.tutorial import write_tutorial_summary; write_tutorial_summary()"')
    assert json.loads(summary.read_text())["failed"] == []
