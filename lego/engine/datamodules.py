"""The LightningDataModules of training: `LegoDataModule` over `lego.data`'s pure-torch loaders,
`FeatureDataModule` over a pretrained stem's cached features (`lego.engine.stem`), and
`ResumableDataModule`, which resumes a run's batch stream exactly where its checkpoint stopped.
"""

from __future__ import annotations

import os
from typing import Any

import pytorch_lightning as pl
import torch

from lego.data.datamodule import LegoLoader, make_loader
from lego.data.shapenet import ShapeNetDataset

DEFAULT_CACHE_LIMIT = 2 * 1024**3  # bytes; "auto" caches a split when its cache fits in this


def _want_cache(cache: bool | str, dataset: ShapeNetDataset, limit: int) -> bool:
    if cache == "auto":
        return dataset.cache_bytes() <= limit
    return bool(cache)


class LegoDataModule(pl.LightningDataModule):
    """ShapeNet (3D-R2N2 layout) for training, validation and test from a LegoConfig.

    Uses cfg.image_size, cfg.batch_size, cfg.num_workers, cfg.augment, cfg.seed; training views
    cfg.train_views (0: a count per batch from [cfg.train_views_low, cfg.train_views_high)),
    validation/test views cfg.val_views with the fixed, nested view order; variant "s": one view.

    Args:
        cfg: the LegoConfig.
        root: dataset root; taxonomy_file, categories and `layout` (rendering_template=...,
            voxel_template=...) are passed to ShapeNetDataset.
        cache: True, False or "auto" (cache a split in memory when it takes <= cache_limit bytes).
        test_views: views per test sample (default cfg.val_views).
    """

    def __init__(self, cfg, root: str | os.PathLike, *, taxonomy_file=None, categories=None,
                 cache: bool | str = "auto", cache_limit: int = DEFAULT_CACHE_LIMIT,
                 test_views: int | None = None, **layout):
        super().__init__()
        self.cfg, self.root = cfg, root
        self.taxonomy_file, self.categories, self.layout = taxonomy_file, categories, layout
        self.cache, self.cache_limit = cache, cache_limit
        self.test_views = test_views
        self._datasets: dict[str, ShapeNetDataset] = {}

    # ---------------------------------------------------------------- views per split
    @property
    def train_views(self) -> int | tuple[int, int]:
        cfg = self.cfg
        if cfg.variant == "s":
            return 1
        return (cfg.train_views_low, cfg.train_views_high) if cfg.train_views == 0 else cfg.train_views

    @property
    def eval_views(self) -> int:
        return 1 if self.cfg.variant == "s" else self.cfg.val_views

    def dataset(self, split: str) -> ShapeNetDataset:
        """The split's dataset (built once, cached in memory per `cache`)."""
        if split not in self._datasets:
            cfg = self.cfg
            views = self.train_views
            n = max(views) - 1 if isinstance(views, tuple) else views
            if split != "train":
                n = self.test_views or self.eval_views if split == "test" else self.eval_views
            ds = ShapeNetDataset(self.root, split, image_size=cfg.image_size, n_views=n,
                                 train=split == "train", augment=cfg.augment, seed=cfg.seed,
                                 categories=self.categories, taxonomy_file=self.taxonomy_file,
                                 n_vox=cfg.n_vox, **self.layout)
            if _want_cache(self.cache, ds, self.cache_limit):
                ds.build_cache()
            self._datasets[split] = ds
        return self._datasets[split]

    def setup(self, stage: str | None = None) -> None:
        splits = {"fit": ("train", "val"), "validate": ("val",), "test": ("test",), "predict": ("test",)}
        for split in splits.get(stage, ("train", "val", "test")):
            self.dataset(split)

    def train_dataloader(self) -> LegoLoader:
        cfg = self.cfg
        return make_loader(self.dataset("train"), cfg.batch_size, self.train_views, seed=cfg.seed,
                           shuffle=True, drop_last=True, num_workers=cfg.num_workers)

    def val_dataloader(self) -> LegoLoader:
        cfg = self.cfg
        return make_loader(self.dataset("val"), cfg.batch_size, self.eval_views, seed=cfg.seed,
                           num_workers=cfg.num_workers)

    def test_dataloader(self) -> LegoLoader:
        cfg = self.cfg
        return make_loader(self.dataset("test"), cfg.batch_size, self.test_views or self.eval_views,
                           seed=cfg.seed, num_workers=cfg.num_workers)


class FeatureDataModule(LegoDataModule):
    """Training and validation on a pretrained stem's cached features (cfg.stem == "pretrained").

    `stem` is a `lego.engine.stem.PretrainedStem`. Batches are {"features" (b, v, c, h, w), "volume", "views",
    ids}, drawn by the same `ViewCountBatchSampler` with the same seeds as `LegoDataModule`'s, and
    with the same views per sample (see `lego.engine.stem.FeatureDataset`): only where a split comes from
    differs. The test split is evaluated on images (`lego.engine.evaluate`), through the model's own frozen stem.
    """

    def __init__(self, cfg, stem):
        pl.LightningDataModule.__init__(self)
        self.cfg, self.stem, self.test_views = cfg, stem, None
        self._datasets: dict[str, Any] = {}

    def dataset(self, split: str):
        if split not in self._datasets:
            self._datasets[split] = self.stem.features(split)
        return self._datasets[split]

    def setup(self, stage: str | None = None) -> None:
        for split in ("train", "val") if stage in (None, "fit") else ("val",):
            self.dataset(split)

    def test_dataloader(self):
        raise NotImplementedError("the test split is evaluated on images (lego.engine.evaluate), not on cached features")


# ---------------------------------------------------------------------- exact resume of the data order
class _SkipSampler(torch.utils.data.Sampler):
    """`inner`'s batches of one epoch without the first `skip` (cheap: samplers yield indices/specs)."""

    def __init__(self, inner, skip: int, epoch: int):
        self.inner, self.skip, self.epoch = inner, skip, epoch

    def __len__(self) -> int:
        return max(0, len(self.inner) - self.skip)

    def __iter__(self):
        if hasattr(self.inner, "set_epoch"):
            self.inner.set_epoch(self.epoch)
        it = iter(self.inner)
        for _ in range(self.skip):
            next(it, None)
        return it


class ResumableLoader:
    """Wraps the training DataLoader so that the batches of a run do not depend on where it was resumed.

    At every `iter()` (Lightning calls it at the start of each epoch, and once after restoring a
    checkpoint) the position is derived from the optimizer step count: epoch = global_step // len,
    and the first global_step % len batches of that epoch are skipped. The wrapped sampler must make
    an epoch's batches a pure function of its epoch (`set_epoch`, as `lego.data.ViewCountBatchSampler`
    does). Skipping rebuilds the DataLoader once with a sampler that starts later, so skipped batches
    are never loaded. Assumes one optimizer step per batch (no gradient accumulation, no skipped steps).
    """

    def __init__(self, loader: torch.utils.data.DataLoader, trainer_ref):
        self.loader = loader
        self._trainer_ref = trainer_ref  # callable -> the Trainer (or None)

    @property
    def sampler(self):  # Lightning calls sampler.set_epoch(epoch) through this
        return self.loader.sampler

    @property
    def dataset(self):
        return self.loader.dataset

    def __len__(self) -> int:
        return len(self.loader)

    # Being "stateful" tells Lightning that resuming mid-epoch is supported (the position itself comes
    # from the restored global step).
    def state_dict(self) -> dict[str, int]:
        trainer = self._trainer_ref()
        return {"global_step": int(trainer.global_step)} if trainer is not None else {}

    def load_state_dict(self, state: dict[str, int]) -> None:
        pass

    def position(self) -> tuple[int, int]:
        """(epoch, batches of it already trained) from the Trainer's optimizer step count."""
        trainer = self._trainer_ref()
        n = len(self)
        if trainer is None or n == 0:
            return getattr(self.loader.sampler, "epoch", 0), 0
        return divmod(int(trainer.global_step), n)

    def __iter__(self):
        return self._iterate(*self.position())

    def _iterate(self, epoch: int, skip: int):
        # A generator: its body (and the sampler's read of the epoch) runs at the first next(), after
        # Lightning's own set_epoch call, which counts epochs differently after some resumes.
        sampler = self.loader.sampler
        if skip == 0:
            if hasattr(sampler, "set_epoch"):
                sampler.set_epoch(epoch)
            yield from self.loader
            return
        dl = self.loader
        resumed = type(dl)(dl.dataset, sampler=_SkipSampler(sampler, skip, epoch), batch_size=None,
                           collate_fn=dl.collate_fn, num_workers=dl.num_workers, pin_memory=dl.pin_memory,
                           worker_init_fn=dl.worker_init_fn, timeout=dl.timeout)
        yield from resumed


class ResumableDataModule(pl.LightningDataModule):
    """Delegates to a LightningDataModule, wrapping its training loader in `ResumableLoader`."""

    def __init__(self, inner: pl.LightningDataModule):
        super().__init__()
        self.inner = inner

    def prepare_data(self) -> None:
        self.inner.prepare_data()

    def setup(self, stage: str) -> None:
        self.inner.trainer = self.trainer
        self.inner.setup(stage)

    def train_dataloader(self):
        return ResumableLoader(self.inner.train_dataloader(), lambda: self.trainer)

    def val_dataloader(self):
        return self.inner.val_dataloader()

    def test_dataloader(self):
        return self.inner.test_dataloader()

    def state_dict(self) -> dict:
        return self.inner.state_dict()

    def load_state_dict(self, state: dict) -> None:
        self.inner.load_state_dict(state)
