"""The ShapeNet (3D-R2N2 layout) reader on a fixture built here."""

import json
import shutil

import numpy as np
import pytest
import torch
from data_fixtures import DEFAULT_CATEGORIES, make_r2n2_dataset

from lego.base.errors import DataError, UsageError
from lego.data.binvox import read_binvox
from lego.data.layout import read_rendering
from lego.data.shapenet import ShapeNetDataset, eval_dataset, list_objects


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    return make_r2n2_dataset(tmp_path_factory.mktemp("r2n2"))


def centre_view(images):
    """Which fixture view each (..., 3, 128, 128) image shows (red = 10 * view + 5 at the centre)."""
    red = images[..., 0, 64, 64] * 0.5 + 0.5
    return (red * 255).round().long().sub(5).div(10, rounding_mode="floor")


def test_splits_and_categories(root):
    tax = json.loads((root / "ShapeNet.json").read_text())
    for split, per_cat in (("train", 2), ("val", 1), ("test", 1)):
        objs = list_objects(root, split)
        assert len(objs) == per_cat * len(DEFAULT_CATEGORIES)
        assert [o.model_id for o in objs] == [m for e in tax for m in e[split]]
    chairs = list_objects(root, "train", categories=["chair"])
    assert {o.taxonomy_id for o in chairs} == {"03001627"} and {o.category for o in chairs} == {"chair"}
    assert len(list_objects(root, "train", categories=["02691156", "table"])) == 4
    with pytest.raises(UsageError, match="lamp"):
        list_objects(root, "train", categories=["lamp"])
    with pytest.raises(UsageError, match="split"):
        list_objects(root, "training")


def test_sample_shapes_dtypes_ranges(root):
    ds = ShapeNetDataset(root, "train", image_size=64, n_views=3)
    s = ds[0]
    assert s["images"].shape == (3, 3, 64, 64) and s["images"].dtype == torch.float32
    assert s["volume"].shape == (32, 32, 32) and s["volume"].dtype == torch.float32
    assert set(s["volume"].unique().tolist()) <= {0.0, 1.0}
    assert isinstance(s["model_id"], str) and s["taxonomy_id"] == ds.objects[0].taxonomy_id
    assert s["category"] == "chair"
    vol = read_binvox(ds.objects[0].voxel)
    assert torch.equal(s["volume"].bool(), torch.from_numpy(vol))
    ev = eval_dataset(root, 64, 2)[0]["images"]
    assert ev.min() >= -1 and ev.max() <= 1  # test pipeline: normalised [0, 1] pixels


def test_batch_contract(root):
    ds = ShapeNetDataset(root, "train", image_size=32)
    b = ds.load_batch([0, 3, 5], 4, seed=1)
    assert b["images"].shape == (3, 4, 3, 32, 32) and b["images"].dtype == torch.float32
    assert b["volume"].shape == (3, 32, 32, 32) and b["volume"].dtype == torch.float32
    assert b["views"].shape == (3, 4)
    for key in ("taxonomy_id", "model_id", "category"):
        assert isinstance(b[key], list) and len(b[key]) == 3 and all(isinstance(x, str) for x in b[key])


def test_fixed_views_are_first_k_and_nested(root):
    ds20 = eval_dataset(root, 128, 20)
    ds3 = eval_dataset(root, 128, 3)
    for i in range(len(ds20)):
        a, b = ds20[i], ds3[i]
        assert a["views"].tolist() == list(range(20))
        assert centre_view(a["images"]).tolist() == list(range(20))  # the right files were read
        assert torch.equal(a["images"][:3], b["images"])
    again = eval_dataset(root, 128, 20)[1]
    assert torch.equal(again["images"], ds20[1]["images"])


def test_fixed_views_with_view_seed_are_a_per_object_order(root):
    ds = eval_dataset(root, 128, 6, view_seed=0)
    orders = [ds.view_order(i) for i in range(len(ds))]
    assert all(sorted(o) == list(range(24)) for o in orders)
    assert len({tuple(o) for o in orders}) > 1  # differs between objects
    assert orders == [eval_dataset(root, 128, 6, view_seed=0).view_order(i) for i in range(len(ds))]
    for i in range(len(ds)):
        s = ds[i]
        assert s["views"].tolist() == orders[i][:6]
        assert centre_view(s["images"]).tolist() == orders[i][:6]


def test_random_views_distinct_and_seeded(root):
    ds = ShapeNetDataset(root, "train", image_size=32, n_views=8)
    a = ds.load_batch(list(range(6)), 8, seed=5)["views"]
    b = ds.load_batch(list(range(6)), 8, seed=5)["views"]
    c = ds.load_batch(list(range(6)), 8, seed=6)["views"]
    assert torch.equal(a, b) and not torch.equal(a, c)
    assert all(len(set(row)) == 8 for row in a.tolist())


def test_cache_gives_identical_batches(root):
    for split in ("train", "test"):
        plain = ShapeNetDataset(root, split, image_size=32, n_views=3)
        cached = ShapeNetDataset(root, split, image_size=32, n_views=3, cache=True)
        x, y = plain.load_batch([0, 1], 3, seed=2), cached.load_batch([0, 1], 3, seed=2)
        assert torch.equal(x["images"], y["images"]) and torch.equal(x["volume"], y["volume"])
        assert cached.cache_bytes() == len(cached) * (24 * 4 * 34 * 34 + 32**3)


def test_layout_is_configurable(root, tmp_path):
    other = tmp_path / "other"
    shutil.copytree(root / "ShapeNetRendering", other / "renders")
    shutil.copytree(root / "ShapeNetVox32", other / "vox")
    shutil.copy(root / "ShapeNet.json", tmp_path / "tax.json")
    ds = ShapeNetDataset(other, "test", image_size=32, taxonomy_file=tmp_path / "tax.json",
                         rendering_template="renders/{taxonomy_id}/{model_id}/rendering/{view:02d}.png",
                         voxel_template="vox/{taxonomy_id}/{model_id}/model.binvox")
    ref = ShapeNetDataset(root, "test", image_size=32)
    assert torch.equal(ds[0]["images"], ref[0]["images"]) and torch.equal(ds[0]["volume"], ref[0]["volume"])


def test_bad_png_names_the_file(tmp_path):
    root = make_r2n2_dataset(tmp_path / "d", categories=["03001627"], n_train=1, n_val=0, n_test=0)
    ds = ShapeNetDataset(root, "train", image_size=32, views="fixed", n_views=2)
    bad = ds.objects[0].renderings[1]
    with open(bad, "wb") as f:
        f.write(b"\x89PNG\r\n\x1a\n garbage")
    with pytest.raises(DataError, match="01.png"):
        ds[0]
    assert str(bad) in str(pytest.raises(DataError, read_rendering, bad).value)


def test_rgb_rendering_is_refused(tmp_path):
    """Renderings must be RGBA: alpha marks the background (the rule `data check` applies too)."""
    from PIL import Image

    p = tmp_path / "x.png"
    Image.fromarray(np.full((5, 5, 3), 7, np.uint8)).save(p)
    with pytest.raises(DataError, match="image mode RGB, expected RGBA"):
        read_rendering(p)
