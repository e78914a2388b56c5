"""Loaders (pure torch): a batch sampler that fixes one view count per batch, and the loader of whole batches.

A batch is built whole by one worker (`ShapeNetDataset.load_batch`), so the image pipeline runs
as batched tensor ops. The sampler yields `BatchSpec(indices, n_views, seed)`; everything random
about a batch derives from (cfg.seed, epoch, global batch index):
  - the shuffle of an epoch from (seed, epoch),
  - the view count of batch j (the paper's [1, 10) draw) from (seed, epoch, j),
  - the views, crops, colours, flips... inside batch j from the spec's seed, itself (seed, epoch, j).
No global RNG is read, so the batches do not depend on the number of workers or on which worker
builds them. Under DDP every rank computes the same global list and takes batches
rank, rank + world, ...; each rank therefore sees different batches with the same counts it
would see alone. (Pass `use_distributed_sampler=False` to the Trainer: the sampler shards itself.)
Lightning calls `set_epoch` on the sampler each epoch (the LightningDataModule is `lego.engine.datamodules.LegoDataModule`); without it, each complete pass over a
LegoLoader advances the sampler's epoch by one.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterator

import torch
from torch.utils.data import DataLoader, Dataset, Sampler

from lego.base.errors import DataError
from lego.data.shapenet import ShapeNetDataset, seeded_generator


@dataclass(frozen=True)
class BatchSpec:
    """One batch to build: dataset indices, the views per sample, and the seed of its draws."""

    indices: tuple[int, ...]
    n_views: int
    seed: int


class ViewCountBatchSampler(Sampler):
    """Yields BatchSpecs; every sample of a batch has the same view count.

    Args:
        n_items: dataset length.
        batch_size: samples per batch.
        views: a fixed count, or (low, high) to draw a count per batch uniformly from [low, high).
        seed: base seed; shuffle: reshuffle every epoch; drop_last: drop the last short batch.
        rank, world_size: DDP shard (default: from torch.distributed if initialised, else 0 / 1).
    """

    def __init__(self, n_items: int, batch_size: int, views: int | tuple[int, int], *, seed: int = 0,
                 shuffle: bool = True, drop_last: bool = True, rank: int | None = None,
                 world_size: int | None = None):
        self.n_items, self.batch_size, self.views = n_items, batch_size, views
        self.seed, self.shuffle, self.drop_last = seed, shuffle, drop_last
        if world_size is None:
            dist = torch.distributed
            initialised = dist.is_available() and dist.is_initialized()
            world_size = dist.get_world_size() if initialised else 1
            rank = dist.get_rank() if initialised else 0
        self.rank, self.world_size = rank or 0, world_size
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def _n_global(self) -> int:
        if self.drop_last and self.n_items >= self.batch_size:  # a dataset smaller than a batch still gives one
            return self.n_items // self.batch_size
        return -(-self.n_items // self.batch_size)

    def __len__(self) -> int:
        return self._n_global() // self.world_size if self.world_size > 1 else self._n_global()

    def view_count(self, epoch: int, batch: int) -> int:
        """The view count of global batch `batch` in `epoch`."""
        if isinstance(self.views, int):
            return self.views
        low, high = self.views
        return int(torch.randint(low, high, (1,), generator=seeded_generator(self.seed, epoch, batch, 1)))

    def specs(self, epoch: int) -> list[BatchSpec]:
        """This rank's batches of `epoch`, in order."""
        if self.shuffle:
            order = torch.randperm(self.n_items, generator=seeded_generator(self.seed, epoch, 0)).tolist()
        else:
            order = list(range(self.n_items))
        out = []
        for j in range(self._n_global()):
            indices = tuple(order[j * self.batch_size:(j + 1) * self.batch_size])
            batch_seed = int(seeded_generator(self.seed, epoch, j, 2).initial_seed())
            out.append(BatchSpec(indices, self.view_count(epoch, j), batch_seed))
        if self.world_size > 1:
            out = out[: len(self) * self.world_size][self.rank::self.world_size]
        return out

    def __iter__(self) -> Iterator[BatchSpec]:
        return iter(self.specs(self.epoch))  # pure: DataLoader may call iter() more than once per pass


@dataclass
class BatchFailure:
    """What a worker returns instead of a batch when a file is bad (re-raised in the main process)."""

    message: str


class BatchDataset(Dataset):
    """Maps a BatchSpec to a whole batch of `dataset`; bad files become a BatchFailure."""

    def __init__(self, dataset: ShapeNetDataset):
        self.dataset = dataset

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, spec: BatchSpec):
        try:
            return self.dataset.load_batch(spec.indices, spec.n_views, spec.seed)
        except DataError as err:
            return BatchFailure(str(err))


def _identity(batch):
    return batch


class LegoLoader(DataLoader):
    """A DataLoader over BatchSpecs that raises a one-line DataError naming the bad file.

    (A plain DataLoader would re-raise a worker's exception with the worker's traceback pasted
    into the message.)
    """

    def __iter__(self):
        sampler = self.sampler
        epoch = getattr(sampler, "epoch", None)
        for batch in super().__iter__():
            if isinstance(batch, BatchFailure):
                raise DataError(batch.message)
            yield batch
        if epoch is not None and sampler.epoch == epoch:  # a full pass: the next one is a new epoch
            sampler.set_epoch(epoch + 1)


def make_loader(dataset: ShapeNetDataset, batch_size: int, views: int | tuple[int, int], *, seed: int = 0,
                shuffle: bool = False, drop_last: bool = False, num_workers: int = 0,
                rank: int | None = None, world_size: int | None = None) -> LegoLoader:
    """A loader of whole batches (see module docstring) over `dataset`."""
    sampler = ViewCountBatchSampler(len(dataset), batch_size, views, seed=seed, shuffle=shuffle,
                                    drop_last=drop_last, rank=rank, world_size=world_size)
    return LegoLoader(BatchDataset(dataset), sampler=sampler, batch_size=None, collate_fn=_identity,
                      num_workers=num_workers, persistent_workers=num_workers > 0)
