"""The plan and the tables: grids, run ids and model keys (`lego.experiments.plan`), the shared model cache, the
report job's success / failure / timeout with papermill, the run record, the collector on hand-made run
folders, and the transcribed paper tables.

Fast: no training here (the workflow and the ablation notebooks run in test_ablation_notebooks.py and
test_workflow.py). The papermill tests execute throw-away notebooks that only write metrics.json or raise.
"""

from __future__ import annotations

import csv
import json
import math
import os
import re
import signal
import sys
import time
from pathlib import Path

import nbformat
import pytest
from data_fixtures import write_fake_ablation_notebook

from lego.base import atomic, views
from lego.base.errors import DataError, UsageError
from lego.base.paths import project_root
from lego.commands.cli import main
from lego.compute import fingerprint
from lego.experiments import ablations, collect, measure, plan
from lego.experiments import tasks as jobs
from lego.experiments.plan import Plan, Settings
from lego.jobs import model_cache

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
    a = plan.run_identity("query_count", **p)
    assert a == plan.run_identity("query_count", **p, RUN_DIR="/else", MODEL_CACHE="/where")  # not in the hash
    assert a["run_id"] == "q6-seed0" == plan.run_id("query_count", 6, 0) and len(a["params_hash"]) == 8
    assert plan.run_identity("query_count", **{**p, "DATA_DIR": "data/x/"})["params_hash"] == a["params_hash"]
    for change in ({"SEED": 1}, {"PRESET": "small"}, {"N_QUERIES": 8}, {"EVAL_VIEWS": "1"}, {"MAX_STEPS": 5}):
        assert plan.run_identity("query_count", **{**p, **change})["params_hash"] != a["params_hash"], change
    # the folder names the arm and the seed only: what else changes the result is in the hash (and the results folder)
    for change, run_id in (({"SEED": 1}, "q6-seed1"), ({"N_QUERIES": 8}, "q8-seed0"), ({"PRESET": "small"}, "q6-seed0"),
                           ({"EVAL_VIEWS": "1"}, "q6-seed0"), ({"MAX_STEPS": 5}, "q6-seed0")):
        assert plan.run_identity("query_count", **{**p, **change})["run_id"] == run_id, change
    assert plan.run_identity("train_views", **{**p, "TRAIN_VIEWS": 0})["run_id"] == "tv1-10-seed0"
    with pytest.raises(UsageError, match="N_QUERIES"):
        plan.run_identity("query_count", PRESET="tiny")
    with pytest.raises(UsageError, match="unknown ablation"):
        plan.run_identity("nope", PRESET="tiny")


def test_configs_share_the_base_model(fake_data):
    key = lambda abl, v: fingerprint.model_key(plan.ablation_config(abl, "tiny", v), fake_data)  # noqa: E731
    base = key("query_count", 12)
    assert key("train_views", 4) == key("decoding_schemes", "lego") == base
    assert key("main_results", "m") == key("train_views", 8) != base
    assert len({base, key("query_count", 2), key("weight_sharing", False), key("weight_sharing", True),
                key("decoding_schemes", "naive")}) == 5
    for shared in (False, True):  # both weight-sharing arms are deeper than the shared setup, and differ only in sharing
        arm = plan.ablation_config("weight_sharing", "tiny", shared)
        assert (arm.n_enc_layers, arm.n_dec_layers, arm.share_layers) == (4, 4, shared)
    s = plan.ablation_config("main_results", "tiny", "s")
    assert (s.variant, s.train_views, s.n_queries) == ("s", 1, 12)
    assert plan.eval_views_for(s, "1,2,4") == [1]
    cfg = plan.ablation_config("train_views", "tiny", 0, seed=3, max_steps=7)
    assert (cfg.train_views, cfg.seed, cfg.max_steps) == (0, 3, 7)
    # the test-time threshold does not change the trained weights, the data does
    import dataclasses

    assert fingerprint.model_key(dataclasses.replace(cfg, threshold=0.5), fake_data) == fingerprint.model_key(cfg, fake_data)
    (fake_data / "ShapeNet.json").write_text("[]")
    assert fingerprint.model_key(cfg, fake_data) != key("train_views", 0)


def test_a_bump_of_the_training_version_retrains(fake_data, monkeypatch):
    cfg = plan.ablation_config("query_count", "tiny", 12)
    before = fingerprint.model_key(cfg, fake_data)
    monkeypatch.setattr(fingerprint, "TRAINING_VERSION", fingerprint.TRAINING_VERSION + 1)
    after = fingerprint.model_key(cfg, fake_data)
    assert after != before and after.rsplit("-", 1)[0] == before.rsplit("-", 1)[0]  # the readable prefix stays


def test_plan_trains_each_unique_model_once(fake_data, tmp_path):
    p = Plan.build(Settings("tiny", str(fake_data), tmp_path / "results", models=str(tmp_path / "models")))
    runs = p.runs
    assert len(runs) == 7 + 4 + 2 + 4 + 2
    assert len({r.model_key for r in runs}) == len(p.models) == 16  # 19 runs, 3 reuse a model another table trains
    assert len({r.run_dir for r in runs}) == 19
    assert sorted(n for m in p.models.values() for n in m.runs) == sorted(r.name for r in runs)
    base = p.models[p.run(runs[5].name).model_key]  # query_count q12: the shared ablation model
    assert len(base.runs) == 3 and base.folder == tmp_path / "models" / base.key and base.eval_views == list(views.DEFAULT_VIEWS)
    assert p.models[runs[-1].model_key].eval_views == [1]  # -S: one view
    # the jobs rebuild the same plan from the sweep's arguments: the same ids and keys
    from lego.commands.cli import build_parser
    from lego.commands.job import settings_from_args

    s = p.settings
    argv = ["--preset", s.preset, "--data", s.data, "--results", s.results, "--models", s.models, "--stems", s.stems,
            "--seeds", str(s.seeds), "--eval-views", s.eval_views, "--max-steps", str(s.max_steps)]
    args = build_parser().parse_args(["job", "model", base.key, *argv])
    again = Plan.build(settings_from_args(args))
    assert [(r.run_id, r.model_key) for r in again.runs] == [(r.run_id, r.model_key) for r in runs]
    two = Plan.build(Settings("tiny", str(fake_data), tmp_path / "results", only=("weight_sharing",), seeds=2)).runs
    assert [(r.params["SHARE_LAYERS"], r.params["SEED"]) for r in two] == [(False, 0), (False, 1), (True, 0), (True, 1)]
    with pytest.raises(UsageError):
        Settings("tiny", str(fake_data), tmp_path, only=("bogus",))
    with pytest.raises(UsageError, match="seeds 0"):
        Settings("tiny", str(fake_data), tmp_path, seeds=0)
    with pytest.raises(UsageError, match="not in this plan"):
        p.model("m-lego-q12-nope")


def test_an_ablation_entry_with_its_own_seed_count_runs_that_many_seeds(fake_data, tmp_path):
    from lego.experiments import ablations, experiment_file

    config = experiment_file.load(None, preset="tiny", data=str(fake_data), results=str(tmp_path / "r"), seeds=1)
    config["ablations"]["weight_sharing"]["seeds"] = 3  # the experiment file's entry: three seeds, the sweep one
    try:
        settings = Settings.from_config(experiment_file.validate(config, "test"))
        runs = Plan.build(settings).runs
        seeds = {name: sorted({r.seed for r in runs if r.ablation == name}) for name in ("weight_sharing", "main_results")}
        assert seeds == {"weight_sharing": [0, 1, 2], "main_results": [0]}
        bad = {**config, "ablations": {**config["ablations"], "weight_sharing": {**config["ablations"]["weight_sharing"],
                                                                                "seeds": 0}}}
        with pytest.raises(UsageError, match="seeds"):
            experiment_file.validate(bad, "test")
    finally:
        ablations.use(experiment_file.load(None))  # the committed entries for the other tests


def test_tiny_settings_shrink(tmp_path):
    tiny = tmp_path / "tiny"
    tiny.mkdir()
    (tiny / "lego_synth.json").write_text(json.dumps({"objects_per_category": 3}))
    assert plan.tiny_settings(str(tiny), "1,2,3,4,5,8", -1) == ("tiny", str(tiny), "1,2,3,4", plan.TINY_MAX_STEPS)
    assert plan.tiny_settings(str(tiny), "8,12", 3)[2:] == ("1", 3)


# ------------------------------------------------------------------------------------ the model cache
def fake_training(monkeypatch) -> list:
    """lego.engine.stem.fit_with_stem (the stem, then lego.engine.train.fit) writes a stand-in model.pt and records (cfg, resume);
    loading returns "model"."""
    import lego.engine.checkpoint
    import lego.engine.stem

    calls = []

    def fake_fit(cfg, data_root, out_dir, resume=False, **kw):
        calls.append((cfg, resume))
        Path(out_dir).mkdir(parents=True, exist_ok=True)
        (Path(out_dir) / "model.pt").write_text("weights")
        return Path(out_dir) / "model.pt"

    monkeypatch.setattr(lego.engine.stem, "fit_with_stem", fake_fit)
    monkeypatch.setattr(lego.engine.checkpoint, "load_model", lambda path, expected=None: ("model", expected))
    monkeypatch.setattr(lego.engine.checkpoint, "checkpoint_info", lambda path: {"global_step": 7})
    return calls


def test_train_or_load_trains_once_and_resumes(fake_data, tmp_path, monkeypatch):
    calls = fake_training(monkeypatch)
    cfg = plan.ablation_config("query_count", "tiny", 12)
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
    from lego.base.presets import resolve
    from lego.experiments.tutorial import ensure_checkpoint

    calls = fake_training(monkeypatch)
    monkeypatch.setenv("LEGO_RUNS_DIR", str(tmp_path / "runs"))
    _, info = model_cache.train_or_load(plan.ablation_config("query_count", "small", 12), fake_data,
                                        tmp_path / "runs" / "models")
    path = ensure_checkpoint("legoformer-m", resolve("small"), fake_data, preset="small")
    assert path == Path(info["path"]) and len(calls) == 1
    ensure_checkpoint("legoformer-m-6q", resolve("small", {"n_queries": 6}), fake_data, preset="small")
    assert len(calls) == 2  # another model identity: trained


def test_data_fingerprint_names_a_missing_dataset(tmp_path):
    with pytest.raises(DataError, match="ShapeNet.json is missing"):
        fingerprint.data_fingerprint(tmp_path / "nope")


# ------------------------------------------------------------------------------------ the report job
FAKE = '''import json, os
from lego.base import atomic
from lego.compute import fingerprint
from lego.experiments import plan
RUN = plan.run_identity("weight_sharing", PRESET=PRESET, DATA_DIR=DATA_DIR, SEED=SEED, EVAL_VIEWS=EVAL_VIEWS,
                        MAX_STEPS=MAX_STEPS, SHARE_LAYERS=SHARE_LAYERS)
if SHARE_LAYERS:
    raise ValueError("deliberate failure for the test")
CFG = plan.ablation_config("weight_sharing", PRESET, SHARE_LAYERS, seed=SEED, max_steps=MAX_STEPS)
MODEL = {"key": fingerprint.model_key(CFG, DATA_DIR)}
atomic.write_json(os.path.join(RUN_DIR, "metrics.json"), {**RUN, "overall": {}, "model": MODEL})'''


@pytest.fixture()
def fake_notebooks(tmp_path, monkeypatch) -> Path:
    """A stand-in weight_sharing notebook (writes metrics.json for vanilla, raises for shared), used by the plan."""
    folder = write_fake_ablation_notebook(tmp_path / "notebooks", FAKE)
    monkeypatch.setenv("LEGO_ABLATION_NOTEBOOKS", str(folder))
    return folder


def sharing_plan(fake_data, tmp_path) -> Plan:
    return Plan.build(Settings("tiny", str(fake_data), str(tmp_path / "results"), models=str(tmp_path / "models"),
                               only=("weight_sharing",)))


def test_a_report_past_its_timeout_is_stopped_and_recorded_as_failed(fake_data, tmp_path, monkeypatch):
    slow = write_fake_ablation_notebook(tmp_path / "notebooks", "import time\ntime.sleep(120)")
    monkeypatch.setenv("LEGO_ABLATION_NOTEBOOKS", str(slow))
    p = sharing_plan(fake_data, tmp_path)
    t0 = time.monotonic()
    with pytest.raises(jobs.JobFailed, match="TimeoutError"):
        jobs.report(p, p.runs[0].name, timeout=8)
    assert time.monotonic() - t0 < 60
    status = json.loads((p.runs[0].run_dir / "status.json").read_text())
    assert (status["status"], status["returncode"]) == ("failed", None)


FLAKY_KERNEL = """
import pathlib, sys
tries = pathlib.Path(sys.argv[1]); tries.write_text(tries.read_text() + "x" if tries.exists() else "x")
if len(tries.read_text()) < int(sys.argv[2]):
    print("RuntimeError: " + sys.argv[3]); sys.exit(1)
print("done")
"""


@pytest.mark.parametrize("message, fails, calls, rc", [
    ("Kernel died before replying to kernel_info", 1, 2, 0),   # a kernel that died starting: started again
    ("Kernel didn't respond in 60 seconds", 9, jobs.KERNEL_START_TRIES, 1),  # never more than the tries
    ("ValueError: the notebook's own error", 9, 1, 1),         # the notebook's own failure: never again
])
def test_a_notebook_whose_kernel_failed_to_start_is_started_again(tmp_path, message, fails, calls, rc):
    script, tries, log = tmp_path / "papermill_stand_in.py", tmp_path / "tries", tmp_path / "papermill.log"
    script.write_text(FLAKY_KERNEL)
    cmd = [sys.executable, str(script), str(tries), str(fails + 1), message]
    assert jobs.run_notebook(cmd, log, dict(os.environ)) == rc
    assert len(tries.read_text()) == calls
    text = log.read_text()
    assert text.count(message) == min(fails, calls)  # the log keeps every attempt
    assert text.rstrip().endswith("done" if rc == 0 else message)


def test_failed_report_is_recorded_and_a_finished_one_is_done(fake_data, fake_notebooks, tmp_path):
    p = sharing_plan(fake_data, tmp_path)
    vanilla, shared = p.runs
    assert vanilla.notebook == fake_notebooks / "weight_sharing.ipynb"
    before = signal.getsignal(signal.SIGTERM)
    assert jobs.report(p, vanilla.name)["status"] == "ok"
    with pytest.raises(jobs.JobFailed, match="deliberate failure for the test"):
        jobs.report(p, shared.name)
    assert signal.getsignal(signal.SIGTERM) is before  # the job's handler is gone again
    assert vanilla.status() == "done" and shared.status() == "failed"
    assert not shared.metrics_path.exists()
    status = json.loads((shared.run_dir / "status.json").read_text())
    assert status["status"] == "failed" and "deliberate failure for the test" in status["error"]
    assert (vanilla.run_dir / "notebook.ipynb").is_file()
    # a finished run whose model changed since (another preset definition, dataset or training code) is pending
    metrics = json.loads(vanilla.metrics_path.read_text())
    atomic.write_json(vanilla.metrics_path, {**metrics, "model": {"key": "m-lego-older-config"}})
    assert vanilla.status() == "pending"
    atomic.write_json(vanilla.metrics_path, metrics)
    assert vanilla.status() == "done"
    # a run killed mid-way (status "running", no metrics.json) is pending again
    atomic.write_json(shared.run_dir / "status.json", {**status, "status": "failed", "params_hash": "other"})
    assert shared.status() == "pending"
    # the run record: one invocation, then a later one keeps the first in its history
    from lego.experiments.run_record import run_record, write_run_record

    record = run_record(p, started=time.time() - 60, executor="local", cores=2)
    write_run_record(record, p.settings.results)
    text = (tmp_path / "results" / "RUN_RECORD.md").read_text()
    assert record["runs_ok"] == 1 and record["cores"] == 2 and record["threads"]["training"] == plan.TRAIN_THREADS
    assert "torch" in text and record["torch"] in text and vanilla.run_id in text
    assert "Every invocation" not in text  # one invocation: no history table
    later = run_record(p, started=time.time(), executor="slurm", cores=1)
    later["wall_seconds_total"] = 12345.0
    write_run_record(later, p.settings.results)
    saved = json.loads((tmp_path / "results" / "RUN_RECORD.json").read_text())
    first_inv, second_inv = saved["invocations"]
    assert (first_inv["executor"], second_inv["executor"], second_inv["wall_seconds_total"]) == ("local", "slurm", 12345.0)
    assert "Every invocation" in (tmp_path / "results" / "RUN_RECORD.md").read_text()


# ------------------------------------------------------------------------------------ the collector
def _metrics(ablation: str, value, seed: int, iou: float, *, preset: str = "tiny", views=(1, 2, 4)) -> dict:
    abl = ablations.ABLATIONS[ablation]
    run = plan.run_identity(ablation, PRESET=preset, DATA_DIR="d", SEED=seed, EVAL_VIEWS="1,2,4", MAX_STEPS=-1,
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
    failed = plan.run_identity("query_count", PRESET="tiny", DATA_DIR="d", SEED=0, EVAL_VIEWS="1,2,4", MAX_STEPS=-1,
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
    assert "19 runs (0 finished but made again), 16 distinct models" in out and "pending" in out
    assert main(["sweep", "--preset", "tiny", "--data", str(tmp_path / "nope")]) == 1
    assert "ShapeNet.json is missing" in capsys.readouterr().err
    assert main(["sweep", "--preset", "tiny", "--data", str(fake_data), "--only", "bogus", "--dry-run"]) == 2
    assert main(["sweep", "--preset", "tiny", "--data", str(fake_data), "--cores", "0"]) == 2
    (tmp_path / "afile").write_text("x")
    assert main(["sweep", "--preset", "tiny", "--data", str(fake_data), "--results", str(tmp_path / "afile")]) == 2
    assert main(["collect", "--results", str(tmp_path / "missing")]) == 2 and not (tmp_path / "missing").exists()
    for bad in (["--max-steps", "0"], ["--max-steps", "-5"], ["--eval-views", "1,30"], ["--seeds", "0"]):
        capsys.readouterr()
        assert main(["sweep", "--preset", "tiny", "--data", str(fake_data), "--dry-run", *bad]) == 2, bad
        err = capsys.readouterr().err.strip().splitlines()
        key = bad[0][2:].replace("-", "_")  # the option, or the setting it sets (a check across settings)
        assert len(err) == 1 and key in err[0].replace("-", "_") and bad[1] in err[0], err  # one line, before any job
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
        return {"git_commit": "x", "command": "c", "preset": "tiny", "seeds": 1, "executor": "local", "data_dir": "d",
                "torch": "t", "python": "p", "cores": 2, "machine_cores": 2, "platform": "l", "finished": "f",
                "wall_seconds_total": 1.0,
                "runs_total": 1, "runs_ok": 1, "runs_failed": 0, "models_trained": 1, "runs": [row]}

    from lego.experiments.run_record import write_run_record

    write_run_record(record("train_views", "tv4-seed0"), results)
    write_run_record(record("query_count", "q12-seed0"), results)  # as `sweep --only query_count`
    saved = json.loads((results / "RUN_RECORD.json").read_text())
    assert [(r["ablation"], r["executed_now"]) for r in saved["runs"]] == [("query_count", True), ("train_views", False)]
    assert saved["runs_total"] == 2
    md = (results / "RUN_RECORD.md").read_text()
    assert "tv4-seed0" in md and "q12-seed0" in md


def test_tutorials_are_executed_into_notebook_and_html(tmp_path, monkeypatch):
    monkeypatch.setenv("LEGO_TINY", "1")
    executed = jobs.tutorial("03_data", tmp_path / "tutorials")
    assert executed == tmp_path / "tutorials" / "03_data.ipynb"
    nb = nbformat.read(executed, as_version=4)
    assert any(c.get("outputs") for c in nb.cells if c.cell_type == "code")
    assert (tmp_path / "tutorials" / "03_data.html").stat().st_size > 10_000
    # readable offline and on another machine: no CDN script, MathJax beside the export, no absolute repository path
    html = (tmp_path / "tutorials" / "03_data.html").read_text(encoding="utf-8")
    assert re.findall(r"<script[^>]*\ssrc=\"([^\"]*)\"", html) == ["mathjax/tex-svg.js"]
    assert (tmp_path / "tutorials" / "mathjax" / "tex-svg.js").is_file()
    outputs = json.dumps([c.get("outputs") for c in nb.cells if c.cell_type == "code"])
    assert str(project_root()) not in outputs, "an executed copy shows this machine's absolute path"
    with pytest.raises(UsageError, match="no tutorial matches"):
        plan.tutorial_notebooks(["99"])
    with pytest.raises(jobs.JobFailed, match="tutorial 99_nope: no notebooks/99_nope.ipynb"):
        jobs.tutorial("99_nope", tmp_path / "tutorials")


def test_collector_leaves_out_runs_of_another_training_recipe(fake_data, tmp_path):
    # a run finished by older training code (another model key) would otherwise be averaged with today's
    # runs of the same setting; the sweep calls it pending, and the tables leave it out and say so
    results = tmp_path / "results"
    current, older = (_metrics("query_count", 2, seed, 0.5 + 0.2 * seed) for seed in (0, 1))
    for m in (current, older):
        m["params"]["DATA_DIR"] = str(fake_data)
    cfg = plan.ablation_config("query_count", "tiny", 2, seed=0, max_steps=-1)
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


def test_a_dry_run_forces_exactly_what_a_real_run_moves_aside(fake_data, tmp_path, monkeypatch):
    """A dry run hands Snakemake, as --forcerun, what a real run moves aside and remakes, so the plan it prints is the
    real run's: a damaged report and the tables; a damaged model only where a run that needs it is made (a present
    report does not remake a missing model: a fresh clone trains nothing), and our own lines count no models."""
    from lego.commands import workflow
    from lego.experiments import experiment_file, outputs
    from lego.experiments.graph import Graph

    config = experiment_file.load(None, preset="tiny", data=str(fake_data), results=str(tmp_path / "r"),
                                  models=str(tmp_path / "m"), only=["query_count"], confirmation="")
    g = Graph(config)
    p = g.plan()
    done, damaged = p.runs[0], p.runs[1]
    for r in p.runs:
        r.metrics_path.parent.mkdir(parents=True)
        r.metrics_path.write_text("{}")
    (tmp_path / "r" / "baselines").mkdir(parents=True)
    Path(g.baselines_output()).write_bytes(b"x")
    for key in (done.model_key, damaged.model_key):
        (tmp_path / "m" / key).mkdir(parents=True)
        (tmp_path / "m" / key / "cache.json").write_text("not json")
    monkeypatch.setattr(outputs, "report_problem", lambda run, digest: "truncated" if run.name == damaged.name else None)
    forced = Graph(config).forced_targets()
    assert g.run_path(damaged) in forced and g.run_path(done) not in forced
    assert g.model_path(damaged.model_key) in forced  # its run is made again: so is its damaged model
    assert g.model_path(done.model_key) not in forced  # its run is done: the damaged model is left alone
    assert "to train" not in workflow.status_lines(p)[-1]