"""The confirmation test set: the same generator drawn with another dataset seed, its own dataset and fingerprint,
and a model trained elsewhere evaluated on it with `python -m lego eval` (evaluation only)."""

from __future__ import annotations

import gzip
import io
import json

import pandas as pd
import pytest
import torch

from lego.base.presets import resolve
from lego.compute.fingerprint import data_fingerprint
from lego.data import synth, taxonomy
from lego.engine.checkpoint import save_model
from lego.model import build_model
from tests.cli_helpers import assert_one_line, run


def test_the_confirmation_draw_is_as_large_as_the_development_split_and_shares_no_object():
    n = synth.PRESETS["small"]
    development = synth.taxonomy_json(n, synth.DEVELOPMENT_SEED)
    confirmation = synth.taxonomy_json(n, synth.CONFIRMATION_SEED)
    assert synth.CONFIRMATION_SEED != synth.DEVELOPMENT_SEED
    assert [e["taxonomy_id"] for e in confirmation] == [e["taxonomy_id"] for e in development]  # same categories
    n_test = sum(len(e["test"]) for e in confirmation)
    assert n_test == sum(len(e["test"]) for e in development) == 416
    seen = {m for e in development for split in ("train", "val", "test") for m in e[split]}
    assert not seen & {m for e in confirmation for m in e["test"]}


@pytest.fixture(scope="module")
def confirmation(tmp_path_factory):
    return synth.confirmation_excerpt(tmp_path_factory.mktemp("confirm") / "ds", synth.PRESETS["tiny"], workers=2,
                                      progress=False)


def test_the_confirmation_set_is_its_own_dataset(confirmation, tmp_path):
    stamp = json.loads((confirmation / taxonomy.STAMP_FILE).read_text())
    assert stamp["seed"] == synth.CONFIRMATION_SEED and stamp["excerpt"]["split"] == "test"
    entries = json.loads((confirmation / taxonomy.TAXONOMY_FILE).read_text())
    n = synth.PRESETS["tiny"]
    assert all(len(e["test"]) == len(synth.splits(n, synth.CONFIRMATION_SEED, e["taxonomy_id"])["test"])
               for e in entries)  # every test object of the draw
    assert all(e["val"] == [] and len(e["train"]) > 0 for e in entries)  # training voxels only (the prior)
    development = synth.generate_excerpt(tmp_path / "dev", n, synth.DEVELOPMENT_SEED, split="test", per_category=1,
                                         workers=2, progress=False)
    assert data_fingerprint(confirmation) != data_fingerprint(development)
    assert synth.confirmation_excerpt(confirmation, n, progress=False) == confirmation  # made once


def test_eval_scores_a_model_on_the_confirmation_set(confirmation, tmp_path, capsys):
    torch.manual_seed(0)
    cfg = resolve("tiny")
    ckpt = save_model(tmp_path / "model.pt", build_model(cfg).eval(), cfg, preset="tiny", commit="abc")
    out = tmp_path / "confirm.json"
    code, _, printed = run(capsys, "eval", "--ckpt", ckpt, "--data", confirmation, "--views", "1,2", "--out", out,
                           "--per-object", "--device", "cpu")
    assert code == 0 and "per_object" in json.loads(printed.strip().splitlines()[-1])
    results = json.loads(out.read_text())
    assert results["meta"]["data_fingerprint"] == data_fingerprint(confirmation)
    frame = pd.read_csv(io.BytesIO(gzip.decompress(out.with_suffix(".per_object.csv.gz").read_bytes())))
    tests = {m for e in json.loads((confirmation / taxonomy.TAXONOMY_FILE).read_text()) for m in e["test"]}
    assert set(frame["model_id"]) == tests and sorted(set(frame["views"])) == [1, 2]
    assert frame["iou_tau0.3"].tolist() == pytest.approx(frame["iou"].tolist(), abs=1e-6)


def test_confirmation_refuses_its_own_settings_from_the_command_line(tmp_path, capsys):
    code, err, _ = run(capsys, "data", "synth", "--out", tmp_path / "x", "--preset", "tiny", "--confirmation",
                       "--seed", "3")
    assert code == 2
    assert_one_line(err, "--confirmation", "--seed")
    assert not (tmp_path / "x").exists()


def test_confirm_scores_every_runs_own_model_and_discusses_the_confirmation_set(confirmation, tmp_path, capsys):
    """Two weight-sharing settings x 2 seeds, each run with its own (untrained, different) tiny model in the models
    cache: `confirm` scores each on the confirmation set beside its run folder, once, and writes the discussion."""
    from lego.base import atomic
    from lego.experiments import confirmation as confirm
    from lego.experiments import plan

    results, models = tmp_path / "results", tmp_path / "models"
    cfg = resolve("tiny")
    for seed in (0, 1):
        for shared in (False, True):
            ident = plan.run_identity("weight_sharing", PRESET="tiny", DATA_DIR="d", SEED=seed, EVAL_VIEWS="1,4",
                                      MAX_STEPS=-1, SHARE_LAYERS=shared)
            key = f"m-test-{seed}-{int(shared)}"
            torch.manual_seed(10 * seed + shared)
            save_model(models / key / "model.pt", build_model(cfg).eval(), cfg, preset="tiny", commit="abc")
            overall = {k: {"iou": 0.5, "fscore": 0.3, "n": 13} for k in ("1", "4")}
            atomic.write_json(results / "weight_sharing" / ident["run_id"] / "metrics.json",
                              {**ident, "preset": "tiny", "seed": seed, "views": [1, 4], "overall": overall,
                               "per_category": {}, "baselines": {}, "extra": {}, "threshold": 0.3,
                               "model": {"key": key}, "finished": "2026-01-01"})
    argv = ("confirm", "--data", confirmation, "--results", results, "--models", models, "--preset", "tiny")
    code, err, out = run(capsys, *argv)
    assert code == 0, err
    assert out.count(": scored on 13 objects") == 4
    folders = confirm.run_folders(results)
    for folder in folders:
        done = json.loads((folder / confirm.FOLDER / confirm.DONE_FILE).read_text())
        assert done["data_fingerprint"] == data_fingerprint(confirmation) and done["views"] == [1, 4]
        frame = pd.read_csv(folder / confirm.FOLDER / "per_object.csv.gz")
        assert len(frame) == 13 * 2 and frame["fscore_ceiling"].between(0, 1).all()
    text = (results / "confirmation.md").read_text()
    assert "the confirmation test set (the same generator drawn with another dataset seed" in text
    assert "(95% interval, 2 seeds × 13 paired objects)" in text and "Holm–Bonferroni" in text
    assert "category prior" not in text  # the prior's baselines are of the development data
    code, _, out = run(capsys, *argv)  # done is its output: nothing is scored twice
    assert code == 0 and out.count("already scored") == 4


def test_confirm_names_a_run_whose_model_is_missing(confirmation, tmp_path, capsys):
    from lego.base import atomic

    atomic.write_json(tmp_path / "results" / "weight_sharing" / "r" / "metrics.json",
                      {"ablation": "weight_sharing", "views": [1], "model": {"key": "m-gone"}, "overall": {}})
    code, err, _ = run(capsys, "confirm", "--data", confirmation, "--results", tmp_path / "results",
                       "--models", tmp_path / "models")
    assert code == 1
    assert_one_line(err, "m-gone", "model.pt", "--models")


def test_confirm_refuses_a_results_folder_without_runs(confirmation, tmp_path, capsys):
    code, err, _ = run(capsys, "confirm", "--data", confirmation, "--results", tmp_path)
    assert code == 2
    assert_one_line(err, "--results", "no finished run folders")
    assert not (tmp_path / "confirmation.md").exists()
