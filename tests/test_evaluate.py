"""Evaluation with backbone-feature reuse, result writers, checkpoints, baselines, predict (tiny preset)."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
import torch
from PIL import Image
from rounding import mean_tolerance, rounding_problems, truth_sizes

from lego.base.presets import resolve
from lego.base.views import parse_views
from lego.engine.checkpoint import load_model, save_model
from lego.engine.evaluate import evaluate, volumes_for_views, write_results
from lego.model import build_model

DATA_OBJECTS = (2, 1, 2)  # per category: train, val, test (the `data` fixture of conftest)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    torch.manual_seed(0)
    cfg = resolve("tiny")
    model = build_model(cfg).eval()
    path = save_model(tmp_path_factory.mktemp("ckpt") / "model.pt", model, cfg, preset="tiny", commit="abc")
    return model, cfg, path


@pytest.mark.parametrize("preset", ["tiny", "tiny-s"])
def test_feature_reuse_gives_the_same_volumes(preset):
    torch.manual_seed(0)
    model = build_model(resolve(preset)).eval()
    images = torch.randn(2, 6, 3, 32, 32)
    reused = volumes_for_views(model, images, [1, 2, 3, 6], reuse_features=True)
    scratch = volumes_for_views(model, images, [1, 2, 3, 6], reuse_features=False)
    for k in reused:  # float32 rounding of the two batch shapes (torch's float32 tolerance), not bit for bit
        torch.testing.assert_close(reused[k], scratch[k], atol=1e-5, rtol=1.3e-6)
    assert not torch.allclose(reused[1], reused[6])  # the view count matters


def test_feature_reuse_gives_the_same_metrics_to_float_rounding(data, tiny):
    """The same to float rounding, not bit for bit: the CNN runs on all views at once in one path and on each prefix
    in the other, which another CPU rounds differently; a voxel at tau may then cross it (tests/rounding.py)."""
    model, cfg, _ = tiny
    a = evaluate(model, cfg, data, [1, 2, 3, 5], reuse_features=True, device="cpu", per_object=True)
    b = evaluate(model, cfg, data, [1, 2, 3, 5], reuse_features=False, device="cpu", per_object=True)
    sizes = truth_sizes(data)
    assert rounding_problems(a["per_object"], b["per_object"], sizes, surface=("fscore",)) == []
    for k in a["overall"]:
        assert a["overall"][k]["iou"] == pytest.approx(b["overall"][k]["iou"], abs=mean_tolerance(sizes))
        assert a["overall"][k]["n"] == b["overall"][k]["n"] and set(a["per_category"][k]) == set(b["per_category"][k])
    assert a["meta"]["n_objects"] == 6 and set(a["per_category"]["1"]) == {"chair", "airplane", "table"}
    o = a["overall"]["2"]
    cats = a["per_category"]["2"]
    assert o["iou_category_mean"] == pytest.approx(np.mean([c["iou"] for c in cats.values()]))
    assert o["iou"] == pytest.approx(sum(c["iou"] * c["n"] for c in cats.values()) / o["n"])
    assert 0 <= o["fscore"] <= 1


def test_writers_are_complete(data, tiny, tmp_path):
    model, cfg, _ = tiny
    res = evaluate(model, cfg, data, [1, 4], max_objects=2, with_fscore=False, per_object=True, device="cpu")
    paths = write_results(res, tmp_path / "out" / "res.json")
    loaded = json.loads(paths["json"].read_text())
    assert loaded["views"] == [1, 4] and len(loaded["per_object"]) == 2
    with open(paths["csv"], newline="") as f:
        table = list(csv.DictReader(f))
    n_cats = len(res["per_category"]["1"])
    assert len(table) == 2 * (n_cats + 2)
    md = paths["md"].read_text()
    assert "| **mean (samples)** |" in md and "F-score" not in md.split("## IoU")[1]
    assert not list((tmp_path / "out").glob("*.tmp"))


def test_parse_views():
    assert parse_views("4,1,2,2") == [1, 2, 4]
    for bad in ("", "0,1", "a,b"):
        with pytest.raises(ValueError):
            parse_views(bad)


def test_checkpoint_round_trip_and_preset_check(tiny):
    from lego.base.errors import UsageError

    model, cfg, path = tiny
    raw = torch.load(path, weights_only=True)
    assert raw["preset"] == "tiny" and raw["git_commit"] == "abc" and raw["config"] == cfg.to_dict()
    loaded, cfg2 = load_model(path, "tiny", overrides=["max_steps=5"])  # training fields may differ
    x = torch.randn(1, 2, 3, 32, 32)
    torch.testing.assert_close(loaded(x)["volume"], model(x)["volume"])
    with pytest.raises(UsageError, match=r"model\.pt.*preset 'tiny'.*preset 'small' expects"):
        load_model(path, "small")


def test_baselines(data):
    from lego.compute.metrics import iou
    from lego.jobs.baselines import THRESHOLDS, evaluate_baselines, load_grids

    res = evaluate_baselines(data, tau=0.3, with_fscore=False)
    train, _ = load_grids(data, "train")
    test, _ = load_grids(data, "test")
    mean = train.float().mean(0)
    for rule in ("best_train", "tau"):
        r = res["baselines"]["mean_grid"][rule]
        want = iou((mean >= r["threshold"]).expand_as(test).contiguous(), test).mean()
        assert r["overall"]["all"]["iou"] == pytest.approx(float(want))
    assert res["baselines"]["mean_grid"]["best_train"]["threshold"] in THRESHOLDS
    assert res["baselines"]["mean_grid"]["tau"]["threshold"] == 0.3
    assert res["meta"]["n_train"] == 6


def test_predict_writes_grid_mesh_and_parts(tiny, tmp_path):
    from lego.commands.cli import main
    from lego.data.binvox import read_binvox

    _, cfg, path = tiny
    rgba = np.zeros((90, 150, 4), np.uint8)
    rgba[20:70, 40:110] = (200, 30, 30, 255)
    Image.fromarray(rgba, "RGBA").save(tmp_path / "a.png")
    rgb = np.full((64, 64, 3), 255, np.uint8)
    rgb[10:50, 20:40] = (10, 200, 10)
    Image.fromarray(rgb, "RGB").save(tmp_path / "b.jpg")
    code = main(["predict", "--ckpt", str(path), str(tmp_path / "a.png"), str(tmp_path / "b.jpg"),
                 "--background", "255,255,255", "--out", str(tmp_path / "pred"), "--threshold", "0.5"])
    assert code == 0
    grid = read_binvox(tmp_path / "pred" / "prediction.binvox")
    volume = np.load(tmp_path / "pred" / "volume.npy")
    np.testing.assert_array_equal(grid, volume >= 0.5)
    assert (tmp_path / "pred" / "prediction.obj").is_file() and (tmp_path / "pred" / "prediction.glb").is_file()
    parts = sorted((tmp_path / "pred" / "parts").glob("part_*.binvox"))
    assert len(parts) == cfg.n_queries
    f = np.load(tmp_path / "pred" / "parts" / "factors.npz")
    assert f["z"].shape == (cfg.n_queries, 32)


def test_predict_input_matches_test_pipeline(tmp_path):
    """A 137px RGBA rendering gives the same model input as the eval dataset's pipeline."""
    from lego.commands.predict import images_to_input, read_image
    from lego.data import transforms as T
    from lego.data.layout import read_rendering

    rgba = np.zeros((137, 137, 4), np.uint8)
    rgba[30:100, 40:90] = (120, 50, 220, 255)
    Image.fromarray(rgba, "RGBA").save(tmp_path / "r.png")
    ours = images_to_input([tmp_path / "r.png"], 32)
    ref = T.eval_pipeline(T.resize_rgba(read_rendering(tmp_path / "r.png")[None], T.cache_side(32))[None], 32)
    torch.testing.assert_close(ours, ref)
    wide = read_image(tmp_path / "r.png")
    assert wide.shape == (4, 137, 137)
