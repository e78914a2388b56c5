"""Each tutorial's digest covers exactly the shipped weights it loads: the declaration
(lego.experiments.tutorial.TUTORIAL_WEIGHTS) names the same models as the notebook's own calls (every
`checkpoint_for(..., shipped=NAME)` and `shipped_checkpoint(..., name=NAME)`, each of which must name one), so a change to
another file of weights/ executes no tutorial again and a change to one it loads does."""

from __future__ import annotations

import re
from pathlib import Path

import nbformat
import pytest

from lego.experiments import tutorial
from lego.experiments.graph import tutorial_digest

ROOT = Path(__file__).resolve().parents[1]
TUTORIALS = sorted(p.stem for p in (ROOT / "notebooks").glob("[0-9][0-9]_*.ipynb"))
CALL = re.compile(r"\b(checkpoint_for|shipped_checkpoint)\(")
NAMED = re.compile(r"""\b(?:shipped|name)=["']([\w.-]+)["']""")


def loaded_weights(source: str) -> tuple[set[str], list[str]]:
    """The shipped models a notebook's code names in its loading calls, and the calls that name none."""
    names, unnamed = set(), []
    for match in CALL.finditer(source):
        depth, end = 0, match.end() - 1
        for end in range(match.end() - 1, len(source)):  # the call's text, to its closing parenthesis
            depth += {"(": 1, ")": -1}.get(source[end], 0)
            if depth == 0:
                break
        call = source[match.start():end + 1]
        found = NAMED.findall(call)
        names.update(found)
        if not found:
            unnamed.append(call[:80])
    return names, unnamed


def code_of(name: str) -> str:
    nb = nbformat.read(ROOT / "notebooks" / f"{name}.ipynb", as_version=4)
    return "\n".join(c.source for c in nb.cells if c.cell_type == "code")


def test_every_tutorial_is_declared():
    assert sorted(tutorial.TUTORIAL_WEIGHTS) == TUTORIALS


@pytest.mark.parametrize("name", TUTORIALS)
def test_the_declaration_names_what_the_notebook_loads(name):
    names, unnamed = loaded_weights(code_of(name))
    assert unnamed == [], f"{name}: a loading call names no shipped model (shipped=... / name=...): {unnamed}"
    assert names == set(tutorial.TUTORIAL_WEIGHTS[name]), (
        f"notebooks/{name}.ipynb loads {sorted(names)}; TUTORIAL_WEIGHTS declares {tutorial.TUTORIAL_WEIGHTS[name]}")
    for model in names:  # each one is shipped: its weights are in the repository
        assert (tutorial.weights_dir() / f"{model}.pt").is_file(), model


def test_the_parser_sees_names_and_unnamed_calls():
    source = 'a = checkpoint_for("m", cfg, data,\n    shipped="small-s-seed0")\nb = shipped_checkpoint(cfg, d)\n'
    assert loaded_weights(source) == ({"small-s-seed0"}, ["shipped_checkpoint(cfg, d)"])


def test_the_digest_moves_with_the_weights_a_tutorial_reads_and_no_other(tmp_path, monkeypatch):
    weights = tmp_path / "weights"
    weights.mkdir()
    for model in ("small-shared-seed0", "small-s-seed0", "unrelated"):
        for suffix in tutorial.SHIPPED_SUFFIXES:
            (weights / f"{model}{suffix}").write_text(f"{model}{suffix}")
    monkeypatch.setattr(tutorial, "weights_dir", lambda: weights)
    assert [p.name for p in tutorial.tutorial_weight_files("01_quickstart")] == [
        "small-shared-seed0.json", "small-shared-seed0.metrics.csv", "small-shared-seed0.pt"]
    before = {n: tutorial_digest(n) for n in ("01_quickstart", "02_blocks", "05_legoformer_s")}
    (weights / "unrelated.pt").write_text("changed")
    assert {n: tutorial_digest(n) for n in before} == before  # no tutorial reads it
    (weights / "small-s-seed0.pt").write_text("changed")
    after = {n: tutorial_digest(n) for n in before}
    assert after["05_legoformer_s"] != before["05_legoformer_s"]
    assert after["01_quickstart"] == before["01_quickstart"] and after["02_blocks"] == before["02_blocks"]
    assert [p.name for p in tutorial.tutorial_weight_files("99_new")] == sorted(p.name for p in weights.iterdir())
