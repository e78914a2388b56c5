"""The pretrained stem (stem="pretrained", lego.engine.stem): cache, features, training on them, block coverage."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch
from data_fixtures import make_r2n2_dataset
from rounding import mean_tolerance, rounding_problems, truth_sizes
from torch.testing import assert_close

from lego.base.errors import ConfigError, DataError
from lego.base.presets import resolve
from lego.compute.metrics import block_coverage
from lego.data import transforms as T
from lego.data.shapenet import ShapeNetDataset
from lego.engine.checkpoint import load_model
from lego.engine.stem import FeatureDataset, ensure_stem, fit_with_stem, pretraining_config

OVERRIDES = ["stem=pretrained", "stem_steps=2", "max_steps=3", "batch_size=4", "val_every_steps=100"]
KW = dict(preset="tiny", progress=False, model_summary=False)


DATA_OBJECTS = (3, 1, 1)  # per category: train, val, test (the `data` fixture of conftest)


@pytest.fixture(scope="module")
def cfg():
    return resolve("tiny", OVERRIDES)


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("stems")


@pytest.fixture(scope="module")
def stem(cfg, data, cache):
    return ensure_stem(cfg, data, cache, preset="tiny")


@pytest.fixture(scope="module")
def trained(cfg, data, cache, tmp_path_factory, stem):
    run = tmp_path_factory.mktemp("run") / "run"
    return fit_with_stem(cfg, data, run, stem_cache=cache, **KW)


def stem_module(cfg, state):
    from lego.model.backbone import cnn_stem

    module, _ = cnn_stem(cfg.cnn_width, cfg.cnn_stages)
    module.load_state_dict(state)
    return module.eval()


def eval_images(data, split, image_size, index, views):
    ds = ShapeNetDataset(data, split, image_size=image_size, train=False)
    return T.eval_pipeline(ds.load_raw(index, views)[None], image_size).float()  # (1, v, 3, S, S)


# ---------------------------------------------------------------------- config
def test_config_values_are_checked():
    with pytest.raises(ConfigError, match="stem"):
        resolve("tiny", ["stem=frozen"])
    with pytest.raises(ConfigError, match="stem"):
        resolve("paper-m", ["stem=pretrained"])
    with pytest.raises(ConfigError, match="stem_steps"):
        resolve("tiny", ["stem_steps=0"])
    pre = pretraining_config(resolve("small-s", ["stem=pretrained", "n_queries=3"]))
    assert (pre.variant, pre.n_queries, pre.train_views, pre.stem, pre.max_steps) == ("m", 12, 4, "trained", 2500)


# ---------------------------------------------------------------------- the cache
def test_files_and_record(stem, data):
    assert not stem.reused
    for name in ("stem.pt", "stem.json", "features-train.npy", "volumes-train.npy", "features-val.npy"):
        assert (stem.folder / name).is_file(), name
    raw = torch.load(stem.stem_path, weights_only=True)
    assert raw["stem_hash"] == stem.stem_hash and set(raw["state_dict"]) == set(stem.state_dict())
    record = stem.record()
    assert record["key"] == stem.key and record["train_split_only"]
    assert record["command"].startswith("python -m lego stem --preset tiny")
    assert record["pretraining_config"]["max_steps"] == 2 and record["pretraining_config"]["stem"] == "trained"
    assert FeatureDataset(stem.folder, "train").features.shape[:2] == (9, 24)


def test_features_are_the_stem_on_the_images(stem, cfg, data):
    module = stem_module(cfg, stem.state_dict())
    feats = stem.features("train")
    for i in (0, 5):
        with torch.no_grad():
            want = module(eval_images(data, "train", cfg.image_size, i, range(24))[0])
        assert_close(torch.from_numpy(np.array(feats.features[i])), want)
    vol = ShapeNetDataset(data, "train", image_size=cfg.image_size).load_volume(5)
    assert_close(torch.from_numpy(feats.volumes[5].astype(np.float32)), vol)


def test_feature_batches_pick_the_image_batches_views(stem, cfg, data):
    images = ShapeNetDataset(data, "train", image_size=cfg.image_size, augment=False).load_batch([2, 0, 7], 4, seed=123)
    feats = stem.features("train").load_batch([2, 0, 7], 4, seed=123)
    assert torch.equal(images["views"], feats["views"])
    assert images["model_id"] == feats["model_id"]
    assert_close(images["volume"], feats["volume"])
    assert feats["features"].shape[:2] == (3, 4)
    val = stem.features("val").load_batch([1], 3, seed=5)
    assert val["views"].tolist() == [[0, 1, 2]]  # fixed, nested views as in eval_dataset


def test_second_call_reuses(stem, cfg, data, cache):
    mtime = (stem.folder / "features-train.npy").stat().st_mtime_ns
    again = ensure_stem(cfg, data, cache, preset="tiny")
    assert again.reused and again.key == stem.key and again.stem_hash == stem.stem_hash
    assert (stem.folder / "features-train.npy").stat().st_mtime_ns == mtime


def test_rebuilt_when_the_stem_or_the_data_changes(stem, cfg, data, tmp_path):
    cache = tmp_path / "stems"
    shutil.copytree(stem.folder, cache / stem.key)
    path = cache / stem.key / "stem.pt"
    raw = torch.load(path, weights_only=True)
    raw["state_dict"] = {k: (v + 0.5 if v.is_floating_point() else v) for k, v in raw["state_dict"].items()}
    torch.save(raw, path)
    old = np.array(FeatureDataset(cache / stem.key, "train").features[0])
    with pytest.raises(DataError, match="stem_hash"):  # old features are never read for the new stem
        FeatureDataset(cache / stem.key, "train", stem_hash="something-else")
    changed = ensure_stem(cfg, data, cache)
    assert changed.reused and changed.stem_hash != stem.stem_hash
    meta = json.loads((changed.folder / "features-train.json").read_text())
    assert meta["stem_hash"] == changed.stem_hash
    assert not np.allclose(np.asarray(changed.features("train").features[0]), old)

    other = make_r2n2_dataset(tmp_path / "other", n_train=2, n_val=1, n_test=1, seed=1)
    moved = ensure_stem(cfg, other, cache)
    assert moved.key != stem.key and not moved.reused and moved.data_fingerprint != stem.data_fingerprint


# ---------------------------------------------------------------------- training on features
def test_trained_model_holds_the_frozen_stem_and_evaluates(trained, stem, cfg, data):
    model, got = load_model(trained)
    assert got.stem == "pretrained"
    for name, value in stem.state_dict().items():  # frozen: weights and BN statistics unchanged
        assert torch.equal(model.embedding.stem.state_dict()[name], value), name
    assert not any(p.requires_grad for p in model.embedding.stem.parameters())
    saved = json.loads((trained.parent / "config.json").read_text())
    assert saved["stem"]["stem_hash"] == stem.stem_hash

    from lego.engine.evaluate import evaluate

    results = evaluate(model, got, data, [1, 2], with_fscore=False, device="cpu")
    assert 0.0 <= results["overall"]["2"]["iou"] <= 1.0
    assert "block_coverage" in results["overall"]["2"]


def test_forward_on_images_equals_decode_of_cached_features(trained, stem, cfg, data):
    model, _ = load_model(trained)
    images = eval_images(data, "val", cfg.image_size, 0, range(4))
    cached = torch.from_numpy(np.array(stem.features("val").features[0, :4]))[None]
    with torch.no_grad():
        from_images = model(images)["volume"]
        from_cache = model.decode(model.embedding.from_features(cached))["volume"]
    assert_close(from_images, from_cache)


def test_evaluating_on_cached_test_features_equals_the_images(trained, stem, cfg, data, cache, tmp_path, monkeypatch):
    from lego.engine.evaluate import evaluate
    from lego.jobs.model_cache import cached_test_features, evaluate_model

    model, got = load_model(trained)
    assert not (stem.folder / "features-test.json").exists()  # made by the first evaluation that needs them
    features = cached_test_features(model, got, data, cache)
    assert features is not None and features.split == "test" and (stem.folder / "features-test.npy").is_file()
    on_images = evaluate(model, got, data, [1, 3], device="cpu", per_object=True)
    from lego.engine.evaluate import evaluate_features

    on_features = evaluate_features(model, got, features, [1, 3], data_root=data, per_object=True)
    assert on_features["meta"]["inputs"] == "cached stem features" and "inputs" not in on_images["meta"]
    assert [r["model_id"] for r in on_features["per_object"]] == [r["model_id"] for r in on_images["per_object"]]
    # the same to float rounding, not bit for bit: stored features against the stem run now (tests/rounding.py)
    sizes = truth_sizes(data)
    assert rounding_problems(on_images["per_object"], on_features["per_object"], sizes,
                             surface=("fscore", "block_coverage")) == []
    assert on_features["overall"]["3"]["iou"] == pytest.approx(on_images["overall"]["3"]["iou"], abs=mean_tolerance(sizes))

    other, _ = load_model(trained)  # a model whose stem is not the cached one is evaluated on the images
    with torch.no_grad():
        next(other.embedding.stem.parameters()).add_(0.1)
    assert cached_test_features(other, got, data, cache) is None
    assert cached_test_features(model, got, data, cache.parent / "no-stems-here") is None
    assert cached_test_features(model, resolve("tiny"), data, cache) is None  # stem="trained": no cache to use

    # the ablation notebooks' evaluate_model finds the stem under runs/stems (LEGO_RUNS_DIR) and uses its features
    monkeypatch.setenv("LEGO_RUNS_DIR", str(tmp_path))
    assert "inputs" not in evaluate_model(model, got, data, [1, 3])["meta"]  # no stem cache there yet: images
    shutil.copytree(stem.folder, tmp_path / "stems" / stem.key)
    cached = evaluate_model(model, got, data, [1, 3])
    assert cached["meta"]["inputs"] == "cached stem features"
    assert cached["overall"]["3"]["iou"] == pytest.approx(on_images["overall"]["3"]["iou"], abs=mean_tolerance(sizes))


def test_resume_on_features(trained, cfg, data, cache):
    run = trained.parent
    more = resolve("tiny", [*OVERRIDES[:-2], "max_steps=5", "batch_size=4", "val_every_steps=100"])
    path = fit_with_stem(more, data, run, resume=True, stem_cache=cache, **KW)
    assert torch.load(path, weights_only=True)["global_step"] == 5


# ---------------------------------------------------------------------- block coverage
def test_block_coverage_hand_built():
    n, tau = 4, 0.3
    z, y, x = (torch.zeros(1, 2, n) for _ in range(3))
    z[0, 0, :2] = y[0, 0, :2] = x[0, 0, :2] = 1.0  # part 0: a solid 2^3 block (8 voxels), itself >= tau
    z[0, 1, 2:] = y[0, 1, 2:] = 1.0
    x[0, 1, 2:] = 0.2  # part 1: 8 voxels at 0.2, below tau on its own
    assert block_coverage(z, y, x, tau).tolist() == [1.0]  # part 1 predicts nothing
    x[0, 1, 2:] = 0.5  # now part 1 is visible too
    assert block_coverage(z, y, x, tau).tolist() == [1.0]
    # two faint parts that only cross tau together: 8 more voxels, none covered
    z2, y2, x2 = (torch.cat([t, torch.zeros(1, 2, n)], 1) for t in (z, y, x))
    for q in (2, 3):
        z2[0, q, 2:] = y2[0, q, 2:] = 1.0
        x2[0, q, :2] = 0.2  # 0.2 + 0.2 = 0.4 >= tau, each part 0.2 < tau
    assert_close(block_coverage(z2, y2, x2, tau), torch.tensor([16 / 24]))
    empty = block_coverage(torch.zeros(2, 3, n), torch.zeros(2, 3, n), torch.zeros(2, 3, n), tau)
    assert torch.isnan(empty).all()
