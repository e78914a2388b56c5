"""Each ablation notebook, executed by the workflow exactly as `python -m lego sweep` executes it
(Snakemake on 2 cores: dataset -> model jobs -> report jobs), on one tiny dataset with 2 training
steps, asserting on its metrics.json.

The settings are chosen so the shared model cache is exercised: query_count (12 queries),
train_views (4 views) and decoding_schemes (lego) need the same base model, which one model job
trains and the three reports load; weight_sharing (shared) and main_results (-S) have their own.
Plus static checks of the notebooks' parameters cells.
"""

from __future__ import annotations

import ast
import json
import math
from pathlib import Path

import nbformat
import pytest

from lego.commands import workflow
from lego.experiments import ablations, measure, outputs, plan

ROOT = Path(__file__).resolve().parents[1]
SETTINGS = {  # executed in this order
    "query_count": 12, "train_views": 4, "weight_sharing": True, "decoding_schemes": "lego", "main_results": "s",
}
EVAL_VIEWS = "1,2"


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    from lego.data.synth import PRESETS, generate

    return generate(tmp_path_factory.mktemp("data") / "synthetic-tiny", PRESETS["tiny"], 0, workers=2,
                    progress=False)


@pytest.fixture(scope="module")
def executed(dataset, tmp_path_factory) -> dict[str, tuple[plan.Run, dict]]:
    """Every notebook executed once by the workflow on 2 cores: {ablation: (its Run, its status.json)}."""
    out_dir = tmp_path_factory.mktemp("sweep")
    settings = plan.Settings("tiny", str(dataset), str(out_dir / "results"), models=str(out_dir / "models"),
                             stems=str(out_dir / "stems"), only=tuple(SETTINGS), eval_views=EVAL_VIEWS, max_steps=2)
    the_plan = plan.Plan.build(settings)
    picked = [r for r in the_plan.runs if r.value == SETTINGS[r.ablation]]
    rc = workflow.run(settings, cores=2, extra=[str(r.metrics_path) for r in picked])  # these runs as targets
    assert rc == 0
    return {r.ablation: (r, json.loads((r.run_dir / "status.json").read_text())) for r in picked}


def _metrics(executed, name) -> dict:
    run, status = executed[name]
    assert status["status"] == "ok", f"{name}: {status.get('error')}\n{status.get('log_tail', '')[-2000:]}"
    return json.loads((run.run_dir / "metrics.json").read_text())


@pytest.mark.parametrize("name", list(SETTINGS))
def test_notebook_writes_its_run_folder(executed, name):
    run, _ = executed[name]
    m = _metrics(executed, name)
    assert m["format"] == measure.METRICS_FORMAT and m["ablation"] == name
    assert m["run_id"] == run.run_id and m["params_hash"] == run.params_hash  # the sweep recognises it as done
    assert run.status() == "done"
    digest = outputs.file_digest([run.notebook])
    assert outputs.report_problem(run, digest) is None  # and the workflow counts it complete: not made again
    assert m["setting"] == {ablations.ABLATIONS[name].param: SETTINGS[name]}
    views = [1] if name == "main_results" else [1, 2]
    assert m["views"] == views and m["n_test_objects"] == 13
    for k in views:
        o = m["overall"][str(k)]
        assert 0.0 <= o["iou"] <= 1.0 and 0.0 <= o["fscore"] <= 1.0 and o["n"] == 13
        assert len(m["per_category"][str(k)]) == 13
        # block coverage kept per category as overall (the per-category table showed "missing" without it);
        # NaN where a category's objects predicted nothing (2 training steps)
        coverage = [c["block_coverage"] for c in m["per_category"][str(k)].values()]
        assert all(isinstance(c, float) and (math.isnan(c) or 0.0 <= c <= 1.0) for c in coverage), coverage
    for b in ("mean_grid", "category_mean"):
        assert 0.0 < m["baselines"][b]["best_train"]["iou"] < 1.0
    assert m["model"]["global_step"] == 2 and m["config"]["max_steps"] == 2
    assert m["env"]["torch"] and m["wall_seconds"] > 0
    cfg = json.loads((run.run_dir / "config.json").read_text())
    assert cfg["preset"] == "tiny" and cfg["config"] == m["config"]
    assert (run.run_dir / "notebook.ipynb").is_file()
    assert (run.run_dir / "figures" / "iou_fscore.png").stat().st_size > 1000
    scenes = sorted(run.run_dir.glob("scene-*.html"))
    assert len(scenes) == 3 and len({p.name for p in scenes}) == 3  # three objects of different categories
    scene = scenes[0].read_text()
    assert 'src="../../assets/meshcat-viewer.min.js"' in scene and "legoCommands" in scene
    assert (run.run_dir / "figures" / "reconstructions.png").stat().st_size > 5000
    from lego.viz.scene import VIEWER_JS

    assert VIEWER_JS.read_text(encoding="utf-8")[:300] not in scene  # the 2.3 MB viewer is not inlined
    assert (run.run_dir.parent.parent / "assets" / "meshcat-viewer.min.js").is_file()


def test_the_shared_model_is_trained_once(executed):
    q, tv, schemes = (_metrics(executed, n) for n in ("query_count", "train_views", "decoding_schemes"))
    # one model job trained it before any report started; each report loaded it
    assert [m["model"]["reused"] for m in (q, tv, schemes)] == [True, True, True]
    assert q["model"]["key"] == tv["model"]["key"] == schemes["model"]["key"]
    run, _ = executed["query_count"]
    record = json.loads((Path(q["model"]["path"]).parent / "cache.json").read_text())
    assert record["key"] == run.model_key and record["resumed"] is False
    assert q["overall"] == tv["overall"]  # the same model on the same test split
    assert _metrics(executed, "weight_sharing")["model"]["key"] != q["model"]["key"]
    folder = Path(q["model"]["path"]).parent
    assert len(list(folder.glob("eval-*.json"))) == 1  # and evaluated once, the results kept beside it


def test_ablation_specific_measurements(executed):
    counts = _metrics(executed, "weight_sharing")["extra"]["param_counts"]
    assert counts["paper_m"]["total"] == 30_590_304  # the paper: 30.6M with sharing
    assert 0 < counts["run"]["total"] < counts["paper_m"]["total"]
    inference = _metrics(executed, "decoding_schemes")["extra"]["inference"]
    assert inference["time_ms_median"] > 0 and inference["batch"] == 4 and inference["views"] == 4
    assert inference["peak_memory_mb"] is None or inference["peak_memory_mb"] > 0
    main = _metrics(executed, "main_results")
    assert main["config"]["variant"] == "s" and main["config"]["train_views"] == 1
    run, _ = executed["query_count"]
    assert (run.run_dir / "figures" / "parts.png").is_file()


def test_each_notebook_ends_with_a_discussion_of_its_numbers(executed):
    for name, (run, _) in executed.items():
        nb = json.loads((run.run_dir / "notebook.ipynb").read_text())
        shown = "".join("".join(o.get("data", {}).get("text/markdown", "")) for c in nb["cells"]
                        for o in c.get("outputs", []))
        assert "What this sweep shows" in shown, name


def test_tables_from_the_executed_runs(executed):
    from lego.experiments import collect

    results = executed["query_count"][0].run_dir.parent.parent
    collect.collect(results)
    md = (results / "query_count.md").read_text()
    q = _metrics(executed, "query_count")
    assert f"{q['overall']['1']['iou']:.3f} (0.617)" in md  # 12 queries at 1 view, beside the paper's
    assert "missing (0.585)" in md  # 2 queries were not run


# ------------------------------------------------------------------------------------ static checks
@pytest.mark.parametrize("name", list(ablations.ABLATIONS))
def test_parameters_cell(name):
    nb = nbformat.read(ROOT / ablations.ABLATIONS[name].notebook, as_version=4)
    tagged = [i for i, c in enumerate(nb.cells) if "parameters" in c.metadata.get("tags", [])]
    assert len(tagged) == 1, "expected exactly one cell tagged `parameters`"
    i = tagged[0]
    assert nb.cells[0].cell_type == "markdown" and nb.cells[0].source.startswith("# ")
    assert [c.cell_type for c in nb.cells[:i]].count("code") == 1, "expected one setup cell before the parameters"
    names = []
    for line in nb.cells[i].source.splitlines():
        tree = ast.parse(line.split("  #")[0])
        target = tree.body[0].targets[0].id
        assert target.isupper(), line
        value = ast.literal_eval(tree.body[0].value)
        assert isinstance(value, (bool, int, float, str)), f"{line}: expected a scalar"
        assert "  # " in line, f"{line}: expected a comment listing the allowed values"
        names.append(target)
    param = ablations.ABLATIONS[name].param
    assert {"ABLATION", "PRESET", "DATA_DIR", "SEED", "EVAL_VIEWS", "RUN_DIR", "MODEL_CACHE", param} <= set(names)
    # the ablation's name is written once, first in the parameters cell (papermill's parameters follow it); an entry
    # that reports through another's notebook (decoding_patches: decoding_schemes.ipynb) is handed its name by papermill
    owner = ablations.ABLATIONS[name].notebook.stem
    assert owner in ablations.ABLATIONS and ablations.ABLATIONS[owner].param == param
    assert nb.cells[i].source.splitlines()[0].startswith(f'ABLATION = "{owner}"  # ')
    code = "\n".join(c.source for c in nb.cells if c.cell_type == "code")
    assert code.count(f'"{owner}"') == 1, "the ablation's name outside its ABLATION line"
    # the next cell hands every parameter to report.setup (which resolves the config and honours LEGO_TINY=1)
    config_call = ast.parse(nb.cells[i + 1].source).body[0].value
    assert ast.unparse(config_call.func) == "report.setup" and ast.unparse(config_call.args[0]) == "ABLATION"
    passed = {k.arg: ast.unparse(k.value) for k in config_call.keywords}
    assert passed == {n: n for n in names if n != "ABLATION"}, passed
    assert "from lego.experiments import" in code and "report" in code and "\nclass " not in code
    assert all(not c.get("outputs") for c in nb.cells if c.cell_type == "code")


def test_the_generic_notebook_reports_any_entry_through_its_parameter():
    """notebooks/ablations/ablation.ipynb: ABLATION first in the parameters cell, naming an entry; the arm's value is
    the entry's own parameter (set by papermill), handed to report.setup under that name."""
    nb = nbformat.read(ROOT / "notebooks" / "ablations" / "ablation.ipynb", as_version=4)
    tagged = [c for c in nb.cells if "parameters" in c.metadata.get("tags", [])]
    assert len(tagged) == 1
    first = ast.parse(tagged[0].source.splitlines()[0]).body[0]
    assert first.targets[0].id == "ABLATION" and ast.literal_eval(first.value) in ablations.ABLATIONS
    code = "\n".join(c.source for c in nb.cells if c.cell_type == "code")
    assert "report.setup(ABLATION," in code and "**{abl.param: VALUE}" in code
    assert all(not c.get("outputs") for c in nb.cells if c.cell_type == "code")
