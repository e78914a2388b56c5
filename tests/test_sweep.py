"""The sweep and the tables: grids and run ids, the shared model cache, skip-finished / failed-run
handling with papermill, the collector on hand-made run folders, and the transcribed paper tables.

Fast: no training here (the ablation notebooks themselves run in test_ablation_notebooks.py). The
papermill tests execute two throw-away notebooks that only write metrics.json or raise.
"""

from __future__ import annotations

import csv
import json
import time
import math
import signal
from pathlib import Path

import nbformat
import pytest

from data_fixtures import write_fake_ablation_notebook
from lego import ablations, atomic, collect, fingerprint, measure, model_cache, sweep, views
from lego.cli import main
from lego.errors import DataError, UsageError

ROOT = Path(__file__).resolve().parents[1]
PAPER = collect.PAPER_DIR


@pytest.fixture()
def fake_data(tmp_path) -> Path:
    """Just enough of a dataset for fingerprints and plans: the taxonomy file."""
    root = tmp_path / "data"
    root.mkdir()
    (root / "ShapeNet.json").write_text(json.dumps([{"taxonomy_id": "03001627", "train": ["a"], "test": ["b"]}]))
    return root


# ------------------------------------------------------------------------------------ grids and ids
def test_grids_are_the_papers():
    assert ablations.ABLATIONS["query_count"].values == (2, 3, 4, 6, 8, 12, 16)
    assert ablations.ABLATIONS["train_views"].values == (2, 4, 8, 0)
    assert ablations.ABLATIONS["decoding_schemes"].values == ("naive", "naive_nar", "naive_full", "lego")
    assert views.parse_views(ablations.EVAL_VIEWS) == [1, 2, 3, 4, 5, 8, 12, 16, 20]
    for abl in ablations.ABLATIONS.values():
        assert (ROOT / abl.notebook).is_file(), abl.notebook
        assert (PAPER / f"{abl.paper_table}.csv").is_file()


def test_run_id_and_hash():
    p = dict(PRESET="tiny", DATA_DIR="data/x", SEED=0, EVAL_VIEWS="1,2", MAX_STEPS=-1, N_QUERIES=6)
    a = ablations.describe_run("query_count", **p)
    assert a == ablations.describe_run("query_count", **p, RUN_DIR="/else", MODEL_CACHE="/where")  # not in the hash
    assert a["run_id"] == f"q6-seed0-{a['params_hash']}" and len(a["params_hash"]) == 8
    assert ablations.describe_run("query_count", **{**p, "DATA_DIR": "data/x/"})["params_hash"] == a["params_hash"]
    for change in ({"SEED": 1}, {"PRESET": "small"}, {"N_QUERIES": 8}, {"EVAL_VIEWS": "1"}, {"MAX_STEPS": 5}):
        assert ablations.describe_run("query_count", **{**p, **change})["params_hash"] != a["params_hash"], change
    assert ablations.describe_run("train_views", **{**p, "TRAIN_VIEWS": 0})["run_id"].startswith("tv1-10-seed0-")
    with pytest.raises(UsageError, match="N_QUERIES"):
        ablations.describe_run("query_count", PRESET="tiny")
    with pytest.raises(UsageError, match="unknown ablation"):
        ablations.describe_run("nope", PRESET="tiny")


def test_configs_share_the_base_model(fake_data):
    key = lambda abl, v: fingerprint.model_key(ablations.ablation_config(abl, "tiny", v), fake_data)  # noqa: E731
    base = key("query_count", 12)
    assert key("train_views", 4) == key("weight_sharing", False) == key("decoding_schemes", "lego") == base
    assert key("main_results", "m") == key("train_views", 8) != base
    assert len({base, key("query_count", 2), key("weight_sharing", True), key("decoding_schemes", "naive")}) == 4
    s = ablations.ablation_config("main_results", "tiny", "s")
    assert (s.variant, s.train_views, s.n_queries) == ("s", 1, 12)
    assert ablations.eval_views_for(s, "1,2,4") == [1]
    cfg = ablations.ablation_config("train_views", "tiny", 0, seed=3, max_steps=7)
    assert (cfg.train_views, cfg.seed, cfg.max_steps) == (0, 3, 7)
    # the test-time threshold does not change the trained weights, the data does
    import dataclasses

    assert fingerprint.model_key(dataclasses.replace(cfg, threshold=0.5), fake_data) == fingerprint.model_key(cfg, fake_data)
    (fake_data / "ShapeNet.json").write_text("[]")
    assert fingerprint.model_key(cfg, fake_data) != key("train_views", 0)


def test_a_change_of_the_training_code_retrains(fake_data, monkeypatch):
    cfg = ablations.ablation_config("query_count", "tiny", 12)
    before = fingerprint.model_key(cfg, fake_data)
    assert fingerprint.code_fingerprint() == fingerprint.code_fingerprint(fingerprint.TRAINING_CODE) != fingerprint.code_fingerprint(("sweep.py",))
    monkeypatch.setattr(fingerprint, "code_fingerprint", lambda patterns=fingerprint.TRAINING_CODE: "edited")
    assert fingerprint.model_key(cfg, fake_data) != before


def test_plan_trains_each_unique_model_once(fake_data, tmp_path):
    runs = sweep.plan("tiny", str(fake_data), tmp_path / "results", model_cache=str(tmp_path / "models"))
    assert len(runs) == 7 + 4 + 2 + 4 + 2
    assert len({r.model_key for r in runs}) == 15  # 19 runs, 4 reuse a model another table trains
    assert len({r.run_dir for r in runs}) == 19
    two = sweep.plan("tiny", str(fake_data), tmp_path / "results", only=["weight_sharing"], seeds=2)
    assert [(r.params["SHARE_LAYERS"], r.params["SEED"]) for r in two] == [(False, 0), (False, 1), (True, 0), (True, 1)]
    with pytest.raises(UsageError):
        sweep.plan("tiny", str(fake_data), tmp_path, only=["bogus"])


def test_next_runnable_skips_models_being_trained(fake_data, tmp_path):
    runs = sweep.plan("tiny", str(fake_data), tmp_path, only=["train_views", "weight_sharing"])
    tv2, tv4, tv8, tv0, vanilla, shared = runs
    assert sweep.next_runnable([tv4, vanilla, shared], set()) is tv4
    assert sweep.next_runnable([vanilla, shared], {tv4.model_key}) is shared  # vanilla would wait for tv4's training
    assert sweep.next_runnable([vanilla], {tv4.model_key}) is None


def test_scheduling_cost_on_images_counts_views_outputs_and_steps(fake_data, tmp_path):
    runs = {r.name.split("/")[1].split("-seed")[0]: r for r in
            sweep.plan("tiny", str(fake_data), tmp_path, only=["train_views", "main_results", "decoding_schemes"])}
    assert all(r.config().stem != "pretrained" for r in runs.values())
    cost = {name: sweep.relative_cost(r) for name, r in runs.items()}
    assert cost["tv2"] < cost["tv4"] < cost["tv8"]  # the backbone runs once per training view
    assert cost["naive"] > cost["lego"]  # one output per 3D patch against 12 queries
    assert cost["s"] < cost["tv4"]  # -S sees one view (tiny trains both the same number of steps)


def test_scheduling_cost_on_cached_features_follows_scheme_and_steps(fake_data, tmp_path):
    """`small` trains on a pretrained stem's cached features: the scheme and the step count set the cost, the views
    barely (they once put the 8-view model ahead of the naive schemes, which take twice as long a step)."""
    from lego.config import resolve

    runs = {r.name.split("/")[1].split("-seed")[0]: r for r in
            sweep.plan("small", str(fake_data), tmp_path, only=["train_views", "main_results", "decoding_schemes"])}
    assert all(r.config().stem == "pretrained" for r in runs.values())
    cost = {name: sweep.relative_cost(r) for name, r in runs.items()}
    assert cost["naive"] > cost["naive_nar"] > cost["naive_full"] > cost["tv8"] > cost["tv4"] > cost["tv2"]
    assert cost["tv8"] < 1.2 * cost["tv4"]
    assert cost["lego"] == cost["tv4"]  # the same model
    steps = resolve("small-s").max_steps / resolve("small").max_steps
    assert cost["s"] == pytest.approx(steps * sweep.S_STEP_COST * cost["tv4"])
    order = [r.name.split("/")[1].split("-seed")[0] for r in sorted(runs.values(), key=sweep.relative_cost, reverse=True)]
    assert order[:4] == ["naive", "naive_nar", "s", "naive_full"]  # the longest runs start first (as measured)


def test_tiny_settings_shrink(tmp_path):
    tiny = tmp_path / "tiny"
    tiny.mkdir()
    (tiny / "lego_synth.json").write_text(json.dumps({"objects_per_category": 3}))
    assert ablations.tiny_settings(str(tiny), "1,2,3,4,5,8", -1) == ("tiny", str(tiny), "1,2,3,4", ablations.TINY_MAX_STEPS)
    assert ablations.tiny_settings(str(tiny), "8,12", 3)[2:] == ("1", 3)


# ------------------------------------------------------------------------------------ the model cache
def fake_training(monkeypatch) -> list:
    """lego.train.fit writes a stand-in model.pt and records (cfg, resume); loading returns "model"."""
    import lego.checkpoint
    import lego.train

    calls = []

    def fake_fit(cfg, data_root, out_dir, resume=False, **kw):
        calls.append((cfg, resume))
        Path(out_dir).mkdir(parents=True, exist_ok=True)
        (Path(out_dir) / "model.pt").write_text("weights")
        return Path(out_dir) / "model.pt"

    monkeypatch.setattr(lego.train, "fit", fake_fit)
    monkeypatch.setattr(lego.checkpoint, "load_model", lambda path, expected=None: ("model", expected))
    monkeypatch.setattr(lego.checkpoint, "checkpoint_info", lambda path: {"global_step": 7})
    return calls


def test_train_or_load_trains_once_and_resumes(fake_data, tmp_path, monkeypatch):
    calls = fake_training(monkeypatch)
    cfg = ablations.ablation_config("query_count", "tiny", 12)
    cache = tmp_path / "models"
    model, info = model_cache.train_or_load(cfg, fake_data, cache)
    assert model == "model" and info["reused"] is False and [r for _, r in calls] == [False]
    model, again = model_cache.train_or_load(cfg, fake_data, cache)
    assert again["reused"] is True and again["key"] == info["key"] and [r for _, r in calls] == [False]
    # killed mid-training: a checkpoint but no cache.json -> resume; no checkpoint -> start over
    folder = cache / info["key"]
    (folder / "cache.json").unlink()
    (folder / "checkpoints").mkdir()
    (folder / "checkpoints" / "last.ckpt").write_text("state")
    model_cache.train_or_load(cfg, fake_data, cache)
    assert [r for _, r in calls] == [False, True]
    assert json.loads((folder / "cache.json").read_text())["resumed"] is True
    assert model_cache.cached_model_path(cfg, fake_data, cache) == folder / "model.pt"


def test_a_tutorial_reuses_the_model_the_sweep_trained(fake_data, tmp_path, monkeypatch):
    """notebook 04's `resolve("small")` is the ablations' shared model: one training serves both."""
    from lego.config import resolve
    from lego.tutorial import ensure_checkpoint

    calls = fake_training(monkeypatch)
    monkeypatch.setenv("LEGO_RUNS_DIR", str(tmp_path / "runs"))
    _, info = model_cache.train_or_load(ablations.ablation_config("query_count", "small", 12), fake_data,
                                        tmp_path / "runs" / "models")
    path = ensure_checkpoint("legoformer-m", resolve("small"), fake_data, preset="small")
    assert path == Path(info["path"]) and len(calls) == 1
    ensure_checkpoint("legoformer-m-6q", resolve("small", {"n_queries": 6}), fake_data, preset="small")
    assert len(calls) == 2  # another model identity: trained


def test_data_fingerprint_names_a_missing_dataset(tmp_path):
    with pytest.raises(DataError, match="ShapeNet.json is missing"):
        fingerprint.data_fingerprint(tmp_path / "nope")


# ------------------------------------------------------------------------------------ papermill runs
FAKE = '''import json, os
from lego import ablations, atomic, fingerprint
RUN = ablations.describe_run("weight_sharing", PRESET=PRESET, DATA_DIR=DATA_DIR, SEED=SEED, EVAL_VIEWS=EVAL_VIEWS,
                         MAX_STEPS=MAX_STEPS, SHARE_LAYERS=SHARE_LAYERS)
if SHARE_LAYERS:
    raise ValueError("deliberate failure for the test")
CFG = ablations.ablation_config("weight_sharing", PRESET, SHARE_LAYERS, seed=SEED, max_steps=MAX_STEPS)
MODEL = {"key": fingerprint.model_key(CFG, DATA_DIR)}
atomic.write_json(os.path.join(RUN_DIR, "metrics.json"), {**RUN, "overall": {}, "model": MODEL})'''


@pytest.fixture()
def fake_notebooks(tmp_path) -> Path:
    """A stand-in weight_sharing notebook: writes metrics.json for vanilla, raises for shared."""
    return write_fake_ablation_notebook(tmp_path / "notebooks", FAKE)


def test_a_run_past_its_timeout_is_stopped_and_recorded_as_failed(fake_data, tmp_path):
    slow = write_fake_ablation_notebook(tmp_path / "notebooks", "import time\ntime.sleep(120)")
    run = sweep.plan("tiny", str(fake_data), tmp_path / "results", only=["weight_sharing"],
                     model_cache=str(tmp_path / "models"))[0]
    status = sweep.execute(run, timeout=8, notebook_dir=slow, log=lambda *_: None)
    assert (status["status"], status["returncode"]) == ("failed", -1)
    assert status["error"] == "TimeoutError: run exceeded 8 s"
    assert status["wall_seconds"] < 60 and not sweep._CHILDREN  # stopped, and no longer registered


def test_failed_run_is_recorded_and_finished_runs_are_skipped(fake_data, fake_notebooks, tmp_path):
    runs = sweep.plan("tiny", str(fake_data), tmp_path / "results", only=["weight_sharing"],
                      model_cache=str(tmp_path / "models"))
    vanilla, shared = runs
    before = signal.getsignal(signal.SIGTERM)
    first = sweep.run_sweep(runs, notebook_dir=fake_notebooks, progress=False, log=lambda *_: None)
    # the sweep's SIGTERM handler is gone again: a kernel that ran a sweep, and the pools it forks later
    # (which terminate their workers with SIGTERM), keep the handler they had
    assert signal.getsignal(signal.SIGTERM) is before
    assert (first["ok"], first["failed"], first["skipped"]) == (1, 1, 0)
    assert sweep.run_status(vanilla) == "done" and sweep.run_status(shared) == "failed"
    status = json.loads((shared.run_dir / "status.json").read_text())
    assert status["status"] == "failed" and "deliberate failure for the test" in status["error"]
    assert (vanilla.run_dir / "notebook.ipynb").is_file()
    # a finished run whose model changed since (another preset definition, dataset or training code) is pending
    metrics = json.loads((vanilla.run_dir / "metrics.json").read_text())
    atomic.write_json(vanilla.run_dir / "metrics.json", {**metrics, "model": {"key": "m-lego-older-config"}})
    assert sweep.run_status(vanilla) == "pending"
    atomic.write_json(vanilla.run_dir / "metrics.json", metrics)
    assert sweep.run_status(vanilla) == "done"
    # a run killed mid-way (status "running", no metrics.json) is pending again
    atomic.write_json(shared.run_dir / "status.json", {**status, "status": "running"})
    assert sweep.run_status(shared) == "pending"
    # resume: the finished run is skipped, the failed one is tried again (and fails again) ...
    again = sweep.run_sweep(runs, notebook_dir=fake_notebooks, progress=False, log=lambda *_: None)
    assert (again["ok"], again["failed"], again["skipped"]) == (0, 1, 1)
    # ... unless asked to leave it
    left = sweep.run_sweep(runs, notebook_dir=fake_notebooks, progress=False, retry_failed=False)
    assert (left["ok"], left["failed"], left["skipped"]) == (0, 0, 2)
    record = sweep.run_record(runs, first, preset="tiny", seeds=1, workers=1, data_dir=str(fake_data))
    sweep.write_run_record(record, tmp_path / "results")
    text = (tmp_path / "results" / "RUN_RECORD.md").read_text()
    assert record["runs_ok"] == 1 and record["runs_failed"] == 1 and record["cores"] >= 1
    assert "torch" in text and record["torch"] in text and vanilla.run_id in text
    assert "Every invocation" not in text  # one invocation: no history table
    # a later invocation (e.g. adding a seed) keeps the first one's command and timing in the history
    later = sweep.run_record(runs, left, preset="tiny", seeds=2, workers=1, data_dir=str(fake_data))
    later["wall_seconds_total"] = 12345.0
    sweep.write_run_record(later, tmp_path / "results")
    saved = json.loads((tmp_path / "results" / "RUN_RECORD.json").read_text())
    first_inv, second_inv = saved["invocations"]
    assert (first_inv["seeds"], first_inv["runs_executed"], first_inv["wall_seconds_total"]) == (1, 2, record["wall_seconds_total"])
    assert (second_inv["seeds"], second_inv["runs_executed"], second_inv["wall_seconds_total"]) == (2, 0, 12345.0)
    assert "Every invocation" in (tmp_path / "results" / "RUN_RECORD.md").read_text()


# ------------------------------------------------------------------------------------ the collector
def _metrics(ablation: str, value, seed: int, iou: float, *, preset: str = "tiny", views=(1, 2, 4)) -> dict:
    abl = ablations.ABLATIONS[ablation]
    run = ablations.describe_run(ablation, PRESET=preset, DATA_DIR="d", SEED=seed, EVAL_VIEWS="1,2,4", MAX_STEPS=-1,
                             **{abl.param: value})
    overall = {str(k): {"iou": iou + 0.01 * k, "fscore": iou / 2, "n": 4} for k in views}
    per_cat = {str(k): {"chair": {"iou": iou, "fscore": iou / 2, "n": 2}, "car": {"iou": iou, "fscore": 0.1, "n": 2}}
               for k in views}
    base = {"mean_grid": {"best_train": {"threshold": 0.25, "iou": 0.11, "fscore": 0.05,
                                         "per_category": {"chair": {"iou": 0.1, "fscore": 0.04, "n": 2}}}},
            "category_mean": {"best_train": {"threshold": 0.3, "iou": 0.22, "fscore": 0.07, "per_category": {}}}}
    return {"format": measure.METRICS_FORMAT, **run, "preset": preset, "seed": seed, "views": list(views),
            "overall": overall, "per_category": per_cat, "baselines": base, "n_test_objects": 4, "threshold": 0.3,
            "extra": {}, "finished": f"2026-01-01T00:00:0{seed}"}


def _write(results: Path, m: dict) -> Path:
    atomic.write_json(results / m["ablation"] / m["run_id"] / "metrics.json", m)
    return results / m["ablation"] / m["run_id"]


def _rows(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_collector_cells_mean_std_missing_failed(tmp_path):
    results = tmp_path / "results"
    _write(results, _metrics("query_count", 2, 0, 0.5))
    _write(results, _metrics("query_count", 2, 1, 0.7))
    _write(results, _metrics("query_count", 12, 0, 0.6))
    failed = ablations.describe_run("query_count", PRESET="tiny", DATA_DIR="d", SEED=0, EVAL_VIEWS="1,2,4", MAX_STEPS=-1,
                                N_QUERIES=4)
    atomic.write_json(results / "query_count" / failed["run_id"] / "status.json",
                            {**failed, "status": "failed", "error": "ValueError: boom"})
    written = collect.collect(results, only=["query_count"], paper_dir=PAPER)
    assert set(written["query_count"]) == {"csv", "md", "tex", "png"}
    rows = _rows(results / "query_count.csv")
    cell = {(r["series"], r["metric"], r["views"]): r for r in rows}
    c = cell[("2 queries", "iou", "1")]
    assert math.isclose(float(c["ours_mean"]), 0.61) and math.isclose(float(c["ours_std"]), math.sqrt(0.02), rel_tol=1e-5)
    assert (c["n_seeds"], c["status"], c["paper"]) == ("2", "ok", "0.585")
    assert cell[("12 queries", "iou", "4")]["paper"] == "0.695" and cell[("12 queries", "iou", "4")]["ours_std"] == ""
    assert cell[("4 queries", "iou", "1")]["status"] == "failed" and cell[("4 queries", "iou", "1")]["ours_mean"] == ""
    assert cell[("3 queries", "fscore", "20")]["status"] == "missing"
    assert cell[("12 queries", "iou", "3")]["status"] == "missing"  # a paper view count we did not evaluate
    base = [r for r in rows if r["status"] == "baseline" and r["metric"] == "iou" and r["views"] == "1"]
    assert sorted(float(r["ours_mean"]) for r in base) == [0.11, 0.22]
    md = (results / "query_count.md").read_text()
    assert "0.610 ± 0.141 (0.585)" in md and "failed (0.606)" in md and "missing (0.598)" in md
    assert "| 16 | " in md  # the paper's rows are there even where we have nothing
    tex = (results / "query_count.tex").read_text()
    assert "0.610$\\pm$0.141 (0.585)" in tex and "\\begin{tabular}" in tex
    assert (results / "figures" / "query_count.png").stat().st_size > 1000
    assert "query_count" in (results / "tables.md").read_text() or "queries" in (results / "tables.md").read_text()


def test_block_coverage_of_a_naive_scheme_is_not_applicable(tmp_path):
    results = tmp_path / "results"
    lego_run = _metrics("decoding_schemes", "lego", 0, 0.6)
    for k in lego_run["overall"].values():
        k["block_coverage"] = 0.5
    _write(results, lego_run)
    _write(results, _metrics("decoding_schemes", "naive", 0, 0.5))  # no parts: no block_coverage in its metrics
    collect.collect(results, only=["decoding_schemes"], paper_dir=PAPER)
    cell = {(r["series"], r["metric"], r["views"]): r for r in _rows(results / "decoding_schemes.csv")}
    assert cell[("Naive", "block_coverage", "4")]["status"] == "n/a"
    assert cell[("LegoFormer-M", "block_coverage", "4")]["ours_mean"] == "0.5"
    assert cell[("Naive-nAR", "block_coverage", "4")]["status"] == "n/a"  # no run, and nothing to miss either
    assert cell[("Naive", "iou", "4")]["status"] == "ok"
    md = (results / "decoding_schemes.md").read_text()
    assert "| 4 | — | — | — | 0.500 |" in md.split("**block coverage")[1]  # the views-as-rows coverage table


def test_collector_extras_and_presets(tmp_path):
    results = tmp_path / "results"
    m = _metrics("weight_sharing", True, 0, 0.4)
    m["extra"] = {"param_counts": {"run": {"total": 46016}, "paper_m": {"total": 30590304}}}
    _write(results, m)
    _write(results, _metrics("weight_sharing", False, 0, 0.5))
    s = _metrics("main_results", "s", 0, 0.3, views=(1,))
    _write(results, s)
    collect.collect(results, paper_dir=PAPER)
    ws = {(r["series"], r["metric"], r["views"]): r for r in _rows(results / "weight_sharing.csv")}
    assert math.isclose(float(ws[("difference", "iou", "1")]["ours_mean"]), -0.1)
    assert ws[("difference", "iou", "1")]["paper"] == "-0.021"
    assert float(ws[("parameter sharing", "params_paper_m", "")]["ours_mean"]) == 30590304
    assert float(ws[("parameter sharing", "params_paper_m", "")]["paper"]) == 30.6e6
    assert "30.59M" in (results / "weight_sharing.md").read_text()
    main = _rows(results / "main_results.csv")
    per_cat = {(r["series"], r["category"], r["metric"]): r for r in main if r["table"] == "single_view_per_category"}
    assert per_cat[("LegoFormer-S", "chair", "iou")]["paper"] == "0.557"
    assert float(per_cat[("LegoFormer-S", "chair", "iou")]["ours_mean"]) == 0.3
    assert per_cat[("LegoFormer-M", "car", "iou")]["status"] == "missing"
    assert (results / "figures" / "main_results_categories.png").is_file()
    # runs of a second preset: the collector must be told which
    _write(results, _metrics("weight_sharing", False, 0, 0.9, preset="small"))
    with pytest.raises(UsageError, match="several presets"):
        collect.collect(results, paper_dir=PAPER)
    collect.collect(results, preset="small", only=["weight_sharing"], paper_dir=PAPER)
    ws = {(r["series"], r["metric"], r["views"]): r for r in _rows(results / "weight_sharing.csv")}
    assert math.isclose(float(ws[("vanilla", "iou", "1")]["ours_mean"]), 0.91)
    assert ws[("parameter sharing", "iou", "1")]["status"] == "missing"


# ------------------------------------------------------------------------------------ the paper's tables
def _paper():
    return collect.load_paper(PAPER)


def _value(paper, table, model, setting, views, metric, category="overall"):
    hits = [r["value"] for r in paper if (r["table"], r["model"], r["setting"], r["views"], r["metric"],
                                          r["category"]) == (table, model, setting, views, metric, category)]
    assert len(hits) == 1, (table, model, setting, views, metric, category, hits)
    return hits[0]


def test_paper_tables_parse_and_spot_check():
    paper = _paper()
    counts = {}
    for r in paper:
        counts[r["table"]] = counts.get(r["table"], 0) + 1
        assert r["metric"] in ("iou", "fscore", "params")
        assert r["metric"] == "params" or -1 < r["value"] < 1
    assert counts == {"multi_view_comparison": 128, "view_count_vs_query_count": 126, "training_view_counts": 90,
                      "weight_sharing": 56, "comparison_decoding_schemes": 72, "comparison_single_view": 364}
    # values read off the .tex by hand: (table, model, setting, views, metric[, category]), value
    spot = [
        (("multi_view_comparison", "LegoFormer-M", "", 1, "iou"), 0.519),
        (("multi_view_comparison", "LegoFormer-M", "", 20, "fscore"), 0.473),
        (("multi_view_comparison", "LegoFormer-S", "", 1, "fscore"), 0.404),
        (("multi_view_comparison", "Pix2Vox++/A", "", 16, "iou"), 0.718),
        (("multi_view_comparison", "3D-R2N2", "", 4, "fscore"), 0.378),
        (("view_count_vs_query_count", "LegoFormer-M", "n_queries=12", 4, "iou"), 0.695),
        (("view_count_vs_query_count", "LegoFormer-M", "n_queries=2", 20, "fscore"), 0.390),
        (("training_view_counts", "LegoFormer-M", "train_views=0", 1, "iou"), 0.601),
        (("training_view_counts", "Pix2Vox++/A", "", 20, "fscore"), 0.462),
        (("weight_sharing", "LegoFormer-M", "share_layers=true", 5, "fscore"), 0.438),
        (("weight_sharing", "LegoFormer-M", "share_layers=false", None, "params", ""), 168e6),
        (("comparison_decoding_schemes", "LegoFormer-M", "scheme=naive_nar", 12, "fscore"), 0.486),
        (("comparison_single_view", "IM-Net", "", 1, "iou", "airplane"), 0.702),
        (("comparison_single_view", "LegoFormer-S", "", 1, "fscore", "watercraft"), 0.386),
        (("comparison_single_view", "Pix2Vox++/A", "", 1, "fscore", "speaker"), 0.152),
    ]
    for key, value in spot:
        assert _value(paper, *key) == value, key
    assert not [r for r in paper if r["model"] == "Pix2Vox/F" and r["metric"] == "fscore"
                and r["table"] == "comparison_single_view"]  # "-" in the paper


def test_paper_tables_agree_with_each_other():
    """The paper's ablations share one model, so its rows must agree across tables (a transcription check)."""
    paper = _paper()
    for metric in ("iou", "fscore"):
        for k in views.DEFAULT_VIEWS:
            base = {_value(paper, "view_count_vs_query_count", "LegoFormer-M", "n_queries=12", k, metric),
                    _value(paper, "training_view_counts", "LegoFormer-M", "train_views=4", k, metric),
                    _value(paper, "weight_sharing", "LegoFormer-M", "share_layers=false", k, metric),
                    _value(paper, "comparison_decoding_schemes", "LegoFormer-M", "scheme=lego", k, metric)}
            assert len(base) == 1, (metric, k, base)
            assert (_value(paper, "training_view_counts", "LegoFormer-M", "train_views=8", k, metric)
                    == _value(paper, "multi_view_comparison", "LegoFormer-M", "", k, metric))
            diff = _value(paper, "weight_sharing", "LegoFormer-M", "difference", k, metric)
            shared = _value(paper, "weight_sharing", "LegoFormer-M", "share_layers=true", k, metric)
            assert abs(shared - base.pop() - diff) < 0.0015, (metric, k)
        for model in ("LegoFormer-M", "LegoFormer-S", "Pix2Vox++/A", "3D-R2N2"):
            assert (_value(paper, "comparison_single_view", model, "", 1, metric)
                    == _value(paper, "multi_view_comparison", model, "", 1, metric))


# ------------------------------------------------------------------------------------ the command line
def test_cli(fake_data, tmp_path, capsys):
    assert main(["sweep", "--preset", "tiny", "--data", str(fake_data), "--results", str(tmp_path / "r"),
                 "--models", str(tmp_path / "m"), "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "19 runs, 15 distinct models (15 to train)" in out and "pending" in out
    assert main(["sweep", "--preset", "tiny", "--data", str(tmp_path / "nope")]) == 1
    assert "ShapeNet.json is missing" in capsys.readouterr().err
    assert main(["sweep", "--preset", "tiny", "--data", str(fake_data), "--only", "bogus", "--dry-run"]) == 2
    assert main(["sweep", "--preset", "tiny", "--data", str(fake_data), "--workers", "0"]) == 2
    results = tmp_path / "r2"
    _write(results, _metrics("train_views", 4, 0, 0.5))
    assert main(["collect", "--results", str(results), "--only", "train_views"]) == 0
    assert (results / "train_views.md").is_file() and (results / "train_views.tex").is_file()


def test_collect_only_keeps_every_ablation_in_tables_md(tmp_path):
    """`sweep/collect --only X` rewrites X's files, and tables.md still holds every ablation with run folders."""
    results = tmp_path / "results"
    _write(results, _metrics("query_count", 12, 0, 0.6))
    _write(results, _metrics("train_views", 8, 0, 0.5))
    collect.collect(results, paper_dir=PAPER, figures=False)
    (results / "train_views.md").write_text("untouched")
    written = collect.collect(results, only=["query_count"], paper_dir=PAPER, figures=False)
    assert set(written) == {"query_count"}
    tables = (results / "tables.md").read_text()
    assert ablations.ABLATIONS["query_count"].title in tables and ablations.ABLATIONS["train_views"].title in tables
    assert ablations.ABLATIONS["decoding_schemes"].title not in tables  # no run folders: no section
    assert (results / "train_views.md").read_text() == "untouched"


def test_run_record_keeps_the_rows_of_ablations_not_planned(tmp_path):
    results = tmp_path / "results"

    def record(ablation: str, run_id: str) -> dict:
        (results / ablation / run_id).mkdir(parents=True, exist_ok=True)
        (results / ablation / run_id / "metrics.json").write_text("{}")
        row = {"ablation": ablation, "run_id": run_id, "status": "done", "executed_now": True, "wall_seconds": 1.0,
               "model_key": "k", "model_reused": False, "train_seconds": 1.0, "error": None}
        return {"git_commit": "x", "command": "c", "preset": "tiny", "seeds": 1, "workers": 1, "data_dir": "d",
                "torch": "t", "python": "p", "cores": 2, "platform": "l", "finished": "f", "wall_seconds_total": 1.0,
                "runs_total": 1, "runs_ok": 1, "runs_failed": 0, "models_trained": 1, "runs": [row]}

    sweep.write_run_record(record("train_views", "tv4-seed0-a"), results)
    sweep.write_run_record(record("query_count", "q12-seed0-b"), results)  # as `sweep --only query_count`
    saved = json.loads((results / "RUN_RECORD.json").read_text())
    assert [(r["ablation"], r["executed_now"]) for r in saved["runs"]] == [("query_count", True), ("train_views", False)]
    assert saved["runs_total"] == 2
    md = (results / "RUN_RECORD.md").read_text()
    assert "tv4-seed0-a" in md and "q12-seed0-b" in md


def test_fillers_take_a_worker_only_when_no_run_can_start(fake_data, fake_notebooks, tmp_path):
    """The tutorials fill the sweep's end: a filler starts once every run has started, on the worker that frees
    first, and each runs once, its return value in the summary in the fillers' order."""
    runs = sweep.plan("tiny", str(fake_data), tmp_path / "results", only=["weight_sharing"],
                      model_cache=str(tmp_path / "models"))
    events = []

    def filler(name):
        def job(log):
            events.append((name, time.time(), [json.loads((r.run_dir / "status.json").read_text())["status"]
                                               for r in runs]))
            log(f"filler {name}")
            return name
        return job

    lines = []
    summary = sweep.run_sweep(runs, workers=2, notebook_dir=fake_notebooks, progress=False, log=lines.append,
                              fillers=[filler("a"), filler("b"), filler("c")])
    assert summary["fillers"] == ["a", "b", "c"] and (summary["ok"], summary["failed"]) == (1, 1)
    assert [e[0] for e in events] == ["a", "b", "c"] and "filler a" in lines
    first_start = min(e[1] for e in events)
    started = [json.loads((r.run_dir / "status.json").read_text())["started"] for r in runs]
    assert all(time.mktime(time.strptime(t, "%Y-%m-%dT%H:%M:%S")) <= first_start for t in started)
    assert events[0][2].count("running") <= 1  # a worker had freed (the other run may still be running)
    # nothing left to run: the fillers still run
    again = sweep.run_sweep(runs, workers=2, notebook_dir=fake_notebooks, progress=False, log=lambda *_: None,
                            retry_failed=False, fillers=[filler("d")])
    assert (again["skipped"], again["fillers"]) == (2, ["d"])


def test_tutorials_are_executed_into_notebook_and_html(tmp_path):
    summary = sweep.execute_tutorials(tmp_path / "tutorials", only=["03", "02"], env={"LEGO_TINY": "1"},
                                      log=lambda *_: None, workers=2)
    assert summary["ok"] == ["02_blocks", "03_data"] and summary["failed"] == []  # the tutorials' order
    assert list(summary["seconds"]) == ["02_blocks", "03_data"]
    assert json.loads((tmp_path / "tutorials" / "summary.json").read_text()) == summary
    executed = nbformat.read(tmp_path / "tutorials" / "02_blocks.ipynb", as_version=4)
    assert any(c.get("outputs") for c in executed.cells if c.cell_type == "code")
    assert (tmp_path / "tutorials" / "02_blocks.html").stat().st_size > 10_000
    with pytest.raises(UsageError, match="no tutorial matches"):
        sweep.tutorial_notebooks(["99"])
    with pytest.raises(UsageError, match="--workers 0"):
        sweep.execute_tutorials(tmp_path / "tutorials", only=["02"], workers=0)


def test_an_only_run_keeps_the_other_tutorials_in_the_summary():
    before = {"ok": ["01_quickstart", "02_blocks"], "failed": ["05_legoformer_s"],
              "seconds": {"01_quickstart": 148.5, "02_blocks": 34.5, "05_legoformer_s": 9.0}}
    now = {"ok": ["05_legoformer_s"], "failed": ["02_blocks"], "seconds": {"05_legoformer_s": 52.0, "02_blocks": 3.0}}
    assert sweep.merged_summary(before, now) == {
        "ok": ["01_quickstart", "05_legoformer_s"], "failed": ["02_blocks"],
        "seconds": {"01_quickstart": 148.5, "02_blocks": 3.0, "05_legoformer_s": 52.0}}
    assert sweep.merged_summary(None, now) == {"ok": ["05_legoformer_s"], "failed": ["02_blocks"],
                                               "seconds": {"02_blocks": 3.0, "05_legoformer_s": 52.0}}


def test_collector_leaves_out_runs_of_another_training_recipe(fake_data, tmp_path):
    # a run finished by older training code (another model key) would otherwise be averaged with today's
    # runs of the same setting; the sweep calls it pending, and the tables leave it out and say so
    results = tmp_path / "results"
    current, older = (_metrics("query_count", 2, seed, 0.5 + 0.2 * seed) for seed in (0, 1))
    for m in (current, older):
        m["params"]["DATA_DIR"] = str(fake_data)
    cfg = ablations.ablation_config("query_count", "tiny", 2, seed=0, max_steps=-1)
    current["model"] = {"key": fingerprint.model_key(cfg, fake_data)}
    older["model"] = {"key": "m-lego-q2-tv4-seed1-0123456789ab"}
    _write(results, current)
    _write(results, older)
    collect.collect(results, only=["query_count"], paper_dir=PAPER, figures=False)
    row = next(r for r in _rows(results / "query_count.csv")
               if r["metric"] == "iou" and r["setting"] == "q2" and r["views"] == "1" and r["category"] == "overall")
    assert (float(row["ours_mean"]), row["n_seeds"]) == (pytest.approx(0.51), "1")  # seed 0 alone
    md = (results / "query_count.md").read_text()
    assert "Left out: 1 finished run(s)" in md and older["run_id"] in md
    # where the dataset is not on this machine the check cannot be made: both runs count
    for m in (current, older):
        m["params"]["DATA_DIR"] = str(tmp_path / "absent")
        _write(results, m)
    collect.collect(results, only=["query_count"], paper_dir=PAPER, figures=False)
    assert "Left out" not in (results / "query_count.md").read_text()
