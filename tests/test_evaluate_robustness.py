"""The evaluation keeps what the threshold-robustness check and the F-score ceiling need: every object's IoU at each
tau of ROBUSTNESS_THRESHOLDS and the F-score of its ground truth against itself, in its records and per_object.csv.gz."""

from __future__ import annotations

import gzip
import io

import pandas as pd
import pytest
import torch

from lego.base.presets import resolve
from lego.compute.metrics import fscore_one
from lego.compute.scoring import ROBUSTNESS_THRESHOLDS
from lego.data import eval_dataset
from lego.engine.evaluate import evaluate
from lego.experiments import measure, robustness
from lego.model import build_model


@pytest.fixture(scope="module")
def records(data):
    torch.manual_seed(0)
    cfg = resolve("tiny")
    model = build_model(cfg).eval()
    res = evaluate(model, cfg, data, [1, 2], per_object=True, device="cpu")
    res_04 = evaluate(model, cfg, data, [1, 2], per_object=True, threshold=0.4, with_fscore=False, device="cpu")
    return cfg, res["per_object"], res_04["per_object"]


def test_iou_at_each_threshold_is_the_iou_an_evaluation_at_that_threshold_gives(records):
    cfg, at_03, at_04 = records
    assert cfg.threshold == 0.3
    for r, r4 in zip(at_03, at_04):
        assert set(r["iou_at"]) == {f"{t:g}" for t in ROBUSTNESS_THRESHOLDS}
        assert r["iou_at"]["0.3"] == r["iou"]  # the evaluation's own tau
        assert r["iou_at"]["0.4"] == r4["iou"]  # what an evaluation at tau = 0.4 scores
        assert r4["iou_at"] == r["iou_at"]  # kept whatever tau the evaluation itself uses
    spread = {r["iou_at"]["0.2"]["1"] - r["iou_at"]["0.5"]["1"] for r in at_03}
    assert spread != {0.0}  # the thresholds are not all the same number


def test_the_fscore_ceiling_is_the_ground_truth_against_itself(records, data):
    cfg, at_03, at_04 = records
    truth = {(it["taxonomy_id"], it["model_id"]): it["volume"] for it in eval_dataset(data, cfg.image_size, 1, split="test")}
    for r in at_03:
        gt = truth[(r["taxonomy_id"], r["model_id"])].numpy() > 0.5
        assert r["fscore_ceiling"] == pytest.approx(fscore_one(gt, gt), abs=1e-6)
        assert 0 < r["fscore_ceiling"] < 1  # two independent samplings of one surface: below 1
    assert all(r["fscore_ceiling"] is None for r in at_04)  # no F-score asked for, no ceiling computed


def test_per_object_file_carries_every_threshold_and_the_ceiling(records):
    _, at_03, _ = records
    frame = pd.read_csv(io.BytesIO(gzip.decompress(measure.per_object_csv(at_03))), dtype={"taxonomy_id": str})
    assert tuple(frame.columns) == measure.PER_OBJECT_FIELDS
    first = frame[(frame["model_id"] == at_03[0]["model_id"]) & (frame["views"] == 2)].iloc[0]
    for t in ROBUSTNESS_THRESHOLDS:
        assert first[robustness.iou_column(t)] == pytest.approx(at_03[0]["iou_at"][f"{t:g}"]["2"], abs=1e-6)
    assert first[robustness.CEILING_COLUMN] == pytest.approx(at_03[0]["fscore_ceiling"], abs=1e-6)
    old = [{k: v for k, v in r.items() if k not in ("iou_at", "fscore_ceiling")} for r in at_03]  # an older cache
    frame = pd.read_csv(io.BytesIO(gzip.decompress(measure.per_object_csv(old))))
    assert frame[robustness.iou_column(0.2)].isna().all() and frame[robustness.CEILING_COLUMN].isna().all()


def test_a_models_evaluation_keeps_its_val_iou_at_each_threshold(data, tmp_path, monkeypatch):
    """evaluate_model also scores the val split (IoU only): the mean at each tau, what chosen_threshold reads."""
    from lego.jobs.model_cache import evaluate_model

    monkeypatch.setenv("LEGO_RUNS_DIR", str(tmp_path))
    torch.manual_seed(0)
    cfg = resolve("tiny")
    model = build_model(cfg).eval()
    res = evaluate_model(model, cfg, data, [1, 2])
    assert res["meta"]["split"] == "test"
    val = evaluate(model, cfg, data, [1, 2], split="val", with_fscore=False, device="cpu")
    val_04 = evaluate(model, cfg, data, [1, 2], split="val", with_fscore=False, threshold=0.4, device="cpu")
    at = res["val_iou_at"]
    assert set(at) == {f"{t:g}" for t in ROBUSTNESS_THRESHOLDS}
    assert at["0.3"]["2"] == pytest.approx(val["overall"]["2"]["iou"])
    assert at["0.4"]["1"] == pytest.approx(val_04["overall"]["1"]["iou"])
    means = {float(t): sum(v.values()) / len(v) for t, v in at.items()}
    assert means[robustness.chosen_threshold(means)] == max(means.values())
