"""View-count batching, determinism, DDP sharding and the LightningDataModule."""

import pytest
import torch
from data_fixtures import make_r2n2_dataset

from lego.base.errors import DataError
from lego.base.presets import resolve
from lego.data.datamodule import ViewCountBatchSampler, make_loader
from lego.data.shapenet import ShapeNetDataset
from lego.engine.datamodules import LegoDataModule


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    return make_r2n2_dataset(tmp_path_factory.mktemp("r2n2"), n_train=4)


def test_counts_follow_the_range_and_are_seeded():
    s = ViewCountBatchSampler(1000, 4, (1, 10), seed=3)
    specs = s.specs(0)
    counts = [b.n_views for b in specs]
    assert len(specs) == 250 and set(counts) == set(range(1, 10))  # [1, 10): 10 never drawn
    assert counts == [b.n_views for b in ViewCountBatchSampler(1000, 4, (1, 10), seed=3).specs(0)]
    assert counts != [b.n_views for b in ViewCountBatchSampler(1000, 4, (1, 10), seed=4).specs(0)]
    assert counts != [b.n_views for b in s.specs(1)]  # a new draw every epoch
    assert {b.n_views for b in ViewCountBatchSampler(100, 4, 7).specs(0)} == {7}


def test_epochs_shuffle_and_cover_everything():
    s = ViewCountBatchSampler(10, 3, 2, seed=0, drop_last=False)
    e0 = [i for b in s.specs(0) for i in b.indices]
    e1 = [i for b in s.specs(1) for i in b.indices]
    assert sorted(e0) == sorted(e1) == list(range(10)) and e0 != e1
    dropped = ViewCountBatchSampler(10, 3, 2, seed=0, drop_last=True)
    assert len(dropped) == 3 and all(len(b.indices) == 3 for b in dropped.specs(0))
    assert len(ViewCountBatchSampler(2, 8, 2, drop_last=True)) == 1  # smaller than a batch: still one
    s.set_epoch(5)
    assert list(s) == list(s) == s.specs(5)


def test_ddp_ranks_split_the_global_batches():
    full = ViewCountBatchSampler(40, 4, (1, 10), seed=1, world_size=1, rank=0).specs(2)
    r0 = ViewCountBatchSampler(40, 4, (1, 10), seed=1, world_size=2, rank=0).specs(2)
    r1 = ViewCountBatchSampler(40, 4, (1, 10), seed=1, world_size=2, rank=1).specs(2)
    assert r0 == full[0::2] and r1 == full[1::2]
    assert not set(i for b in r0 for i in b.indices) & set(i for b in r1 for i in b.indices)


def test_loader_batches_share_a_count_and_match_across_workers(root):
    ds = ShapeNetDataset(root, "train", image_size=32)
    a = list(make_loader(ds, 3, (1, 10), seed=0, shuffle=True, drop_last=True, num_workers=0))
    b = list(make_loader(ds, 3, (1, 10), seed=0, shuffle=True, drop_last=True, num_workers=2))
    assert len(a) == len(b) == 4
    for x, y in zip(a, b):
        v = x["images"].shape[1]
        assert x["images"].shape == (3, v, 3, 32, 32) and x["views"].shape == (3, v)
        assert 1 <= v < 10
        assert torch.equal(x["images"], y["images"]) and x["model_id"] == y["model_id"]


def test_bad_file_in_a_worker_is_one_line_naming_it(tmp_path):
    root = make_r2n2_dataset(tmp_path / "d", categories=["03001627"], n_train=2, n_val=0, n_test=0)
    ds = ShapeNetDataset(root, "train", image_size=32)
    bad = ds.objects[1].voxel
    data = open(bad, "rb").read()
    open(bad, "wb").write(data[:-3])  # truncated binvox
    for workers in (0, 1):
        with pytest.raises(DataError) as err:
            list(make_loader(ds, 2, 2, num_workers=workers))
        msg = str(err.value)
        assert bad in msg and "\n" not in msg and "Traceback" not in msg


def test_datamodule_from_config(root):
    cfg = resolve("tiny", {"train_views": 0, "batch_size": 4, "val_views": 3})
    dm = LegoDataModule(cfg, root, cache=False)
    dm.setup("fit")
    counts = set()
    for epoch in range(3):
        loader = dm.train_dataloader()
        loader.sampler.set_epoch(epoch)  # what Lightning does each epoch
        for batch in loader:
            b, v = batch["images"].shape[:2]
            assert b == 4 and batch["images"].shape[2:] == (3, cfg.image_size, cfg.image_size)
            assert batch["volume"].shape == (4, 32, 32, 32)
            counts.add(v)
    assert loader.sampler.epoch == 3  # a full pass advances the epoch
    assert len(counts) > 1 and all(cfg.train_views_low <= c < cfg.train_views_high for c in counts)
    val = next(iter(dm.val_dataloader()))
    assert val["images"].shape[1] == 3 and val["views"][0].tolist() == [0, 1, 2]
    test = list(dm.test_dataloader())
    assert sum(len(t["model_id"]) for t in test) == 3


def test_datamodule_variant_s_and_fixed_views(root):
    s = LegoDataModule(resolve("tiny-s", {"train_views": 5, "val_views": 4}), root, cache=False)
    assert s.train_views == 1 and s.eval_views == 1
    assert next(iter(s.train_dataloader()))["images"].shape[1] == 1
    m = LegoDataModule(resolve("tiny", {"augment": False}), root, cache=False)
    first = next(iter(m.train_dataloader()))
    assert first["images"].shape[1] == 4
    assert m.dataset("train").augment is False and m.dataset("train")._raw is None
    assert LegoDataModule(resolve("tiny"), root).dataset("train")._raw is not None  # "auto" caches small sets
