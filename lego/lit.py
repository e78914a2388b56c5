"""The one place training code imports Lightning: a LightningModule around the pure-torch model.

`LitLegoFormer` adds what training needs to `lego.model.LegoFormer` and nothing else:
  - Adagrad (or AdamW, `cfg.optimizer`) with a linear warm-up of the learning rate, then constant (§4.1: lr 0.01, 10K steps,
    no decay): lr(step) = cfg.lr * min(1, (step + 1) / cfg.warmup_steps), stepped every optimizer step;
  - the MSE loss on the clipped volume (§3.1), `lego.losses.mse_loss`;
  - IoU at cfg.threshold, logged as `train_iou` / `val_iou` next to `train_loss` / `val_loss` from
    one `_shared_step(batch, mode)`; validation metrics are reduced across ranks (torchmetrics);
  - a stop with a one-line error when the loss is NaN or infinite (`NonFiniteLossError`).
Scheme "naive" is trained with teacher forcing (target = the ground truth) and validated
autoregressively, as §3.2 describes.

Also here: `LegoDataModule` (the LightningDataModule over `lego.data`'s pure-torch loaders),
`FeatureDataModule` (the same over a pretrained stem's cached features, `lego.stem`) and `CSVLogger`, which appends one row per logged step to RUN_DIR/metrics.csv and survives
`--resume` (Lightning's own CSV logger deletes an existing metrics.csv); the callbacks `ExportModel` (model.pt at
each checkpoint), `SignalStop` (tells `lego.stops` when the loop runs) and `ProgressLines` (progress for log files);
`AtomicCheckpointIO` (Lightning's checkpoints written atomically).
"""

from __future__ import annotations

import csv
import hashlib
import math
import os
from pathlib import Path
from typing import Any

import pytorch_lightning as pl
import torch
from pytorch_lightning.loggers import Logger
from pytorch_lightning.plugins import TorchCheckpointIO
from pytorch_lightning.utilities import rank_zero_only
from torch.optim.swa_utils import AveragedModel
from torchmetrics import MeanMetric

from lego.atomic import atomic_path
from lego.data.datamodule import LegoLoader, make_loader
from lego.data.shapenet import ShapeNetDataset
from lego.config import LegoConfig
from lego.losses import NonFiniteLossError, check_finite, clipped_mse_loss, mse_loss
from lego.model import build_model
from lego.model.legoformer import LegoFormer

DEFAULT_CACHE_LIMIT = 2 * 1024**3  # bytes; "auto" caches a split when its cache fits in this


def lr_factor(step: int, warmup_steps: int, schedule: str = "constant", max_steps: int = -1) -> float:
    """Multiplier of cfg.lr at optimizer step `step` (0-based): linear warm-up, then 1 (the reference code,
    schedule "constant"), or a cosine from 1 at the end of warm-up to 0 at `max_steps` (schedule "cosine")."""
    if step < warmup_steps:
        return (step + 1) / warmup_steps
    if schedule == "constant" or max_steps <= warmup_steps:
        return 1.0
    progress = min(1.0, (step - warmup_steps) / (max_steps - warmup_steps))
    return 0.5 * (1.0 + math.cos(math.pi * progress))


def step_seed(seed: int, step: int, rank: int) -> int:
    """Seed of the model's own randomness (dropout) at one training step of one rank.

    A pure function of (seed, step, rank), so a resumed run draws the same dropout masks as an
    uninterrupted one without storing random-generator states in the checkpoint.
    """
    digest = hashlib.sha256(f"lego-step:{seed}:{step}:{rank}".encode()).digest()
    return int.from_bytes(digest[:8], "little") & 0x7FFF_FFFF_FFFF_FFFF


def ema_decay_at(decay: float, n_averaged: int) -> float:
    """The decay of the moving average's update after `n_averaged` updates: min(decay, (1 + n) / (10 + n)), the
    usual warm-up (TensorFlow's ExponentialMovingAverage with num_updates), so that a short run is not an
    average dominated by its first steps' weights."""
    return min(decay, (1.0 + n_averaged) / (10.0 + n_averaged))


def ema_update(decay: float):
    """`AveragedModel`'s multi_avg_fn for an exponential moving average, called once per dtype group: floats
    average = d * average + (1 - d) * current with d = `ema_decay_at(decay, n)` (one foreach kernel); integer
    buffers (BatchNorm's num_batches_tracked, a counter) are copied, where torch's get_ema_multi_avg_fn would
    round them."""

    @torch.no_grad()
    def update(averaged: list[torch.Tensor], current: list[torch.Tensor], n_averaged: torch.Tensor) -> None:
        if averaged[0].is_floating_point():
            torch._foreach_lerp_(averaged, current, 1.0 - ema_decay_at(decay, int(n_averaged)))
        else:
            torch._foreach_copy_(averaged, current)

    return update


class LitLegoFormer(pl.LightningModule):
    """Training wrapper. `config` is a LegoConfig or its `to_dict()`; it is saved as a hyperparameter,
    so a Lightning checkpoint is self-describing (`LitLegoFormer.load_from_checkpoint(path)`)."""

    def __init__(self, config: dict[str, Any] | LegoConfig, preset: str = "custom"):
        super().__init__()
        config_dict = config.to_dict() if isinstance(config, LegoConfig) else dict(config)
        self.save_hyperparameters({"config": config_dict, "preset": preset})
        self.cfg = LegoConfig.from_dict(config_dict, source="LitLegoFormer config")
        self.preset = preset
        self.model = build_model(self.cfg)
        # cfg.ema_decay > 0: an exponential moving average of the weights (float buffers included), updated after
        # every optimizer step; it is what validation sees and what model.pt holds (`delivered_model`). A submodule,
        # so Lightning's checkpoints carry it ("ema.module.*") and --resume continues it.
        self.ema = None
        if self.cfg.ema_decay > 0:
            self.ema = AveragedModel(self.model, multi_avg_fn=ema_update(self.cfg.ema_decay), use_buffers=True)
            self.ema.requires_grad_(False)
        self.val_loss = MeanMetric()  # per-sample means, reduced across ranks at epoch end
        self.val_iou = MeanMetric()

    def delivered_model(self) -> LegoFormer:
        """The weights training delivers: the moving average once it has been updated, else the model itself."""
        if self.ema is not None and int(self.ema.n_averaged) > 0:
            return self.ema.module
        return self.model

    def optimizer_step(self, *args: Any, **kwargs: Any) -> None:
        super().optimizer_step(*args, **kwargs)
        if self.ema is not None:  # here, not in on_train_batch_end: ModelCheckpoint saves before that hook runs
            self.ema.update_parameters(self.model)

    def forward(self, images: torch.Tensor, target: torch.Tensor | None = None) -> dict:
        """images (b, v, 3, S, S) -> the model's output dict (see LegoFormer)."""
        return self.model(images, target=target)

    # ------------------------------------------------------------------ steps
    def _shared_step(self, batch: dict, mode: str) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """-> (loss scalar, per-sample squared error (b,) (None in mode "train"), per-sample IoU (b,)) for mode
        "train" or "val"."""
        from lego.metrics import iou

        volume = batch["volume"]  # (b, n, n, n)
        teacher = self.cfg.scheme == "naive" and mode == "train"  # §3.2: teacher forcing only in training
        target = volume if teacher else None
        model = self.model if mode == "train" else self.delivered_model()
        if "features" in batch:  # stem="pretrained": cached stem features (b, v, c, h, w), the frozen stem's output
            out = model.decode(model.embedding.from_features(batch["features"]), target=target)
        else:
            out = model(batch["images"], target=target)  # images (b, v, 3, S, S)
        pred = out["volume"]  # (b, n, n, n), already clipped to [0, 1]
        # scheme "lego": the same loss from the unclipped sum, in fewer passes over the grid
        loss = clipped_mse_loss(out["volume_sum"], volume) if "volume_sum" in out else mse_loss(pred, volume)
        if mode == "train" and not self._logging_step():  # the IoU is only needed where it is logged
            return loss, None, None
        # (b,), for validation; training logs the batch loss only (a volume-sized op less per step)
        per_sample_mse = ((pred.detach() - volume) ** 2).flatten(1).mean(1) if mode != "train" else None
        per_sample_iou = iou(pred.detach() >= self.cfg.threshold, volume > 0.5).to(pred.dtype)  # (b,)
        return loss, per_sample_mse, per_sample_iou

    def _logging_step(self) -> bool:
        """True at the training steps whose metrics the Trainer writes (every cfg.log_every_steps)."""
        if self._trainer is None:
            return True
        return (self.global_step + 1) % max(1, self.cfg.log_every_steps) == 0

    def on_train_batch_start(self, batch: Any, batch_idx: int) -> None:
        torch.manual_seed(step_seed(self.cfg.seed, self.global_step, self.global_rank))

    def training_step(self, batch: dict, batch_idx: int) -> torch.Tensor:
        loss, _, per_iou = self._shared_step(batch, "train")
        finite = bool(torch.isfinite(loss.detach()))
        if self._trainer is not None:  # all ranks stop together (one all-reduce of a flag under DDP)
            finite_everywhere = self._trainer.strategy.reduce_boolean_decision(finite, all=True)
        else:
            finite_everywhere = finite
        if not finite_everywhere:
            check_finite(loss.detach(), step=self.global_step, batch_idx=batch_idx, epoch=self.current_epoch)
            raise NonFiniteLossError(f"training loss is NaN or infinite on another rank at global step "
                                     f"{self.global_step}, batch {batch_idx} of epoch {self.current_epoch}: stopping the run")
        if per_iou is None:  # not a logging step: nothing to log (Lightning's per-step logging costs as much
            return loss        # as the small models' encoder)
        b = batch["volume"].shape[0]
        self.log("train_loss", loss, on_step=True, on_epoch=False, prog_bar=True, sync_dist=True, batch_size=b)
        self.log("train_iou", per_iou.mean(), on_step=True, on_epoch=False, prog_bar=True, sync_dist=True,
                 batch_size=b)
        self.log("lr", self.optimizers().param_groups[0]["lr"], on_step=True, on_epoch=False, batch_size=b)
        return loss

    def validation_step(self, batch: dict, batch_idx: int) -> None:
        _, per_mse, per_iou = self._shared_step(batch, "val")
        self.val_loss.update(per_mse)
        self.val_iou.update(per_iou)
        # logging the metric objects makes Lightning compute (all-reduce) them once per validation run
        self.log("val_loss", self.val_loss, on_step=False, on_epoch=True, prog_bar=True)
        self.log("val_iou", self.val_iou, on_step=False, on_epoch=True, prog_bar=True)

    # ------------------------------------------------------------------ optimisation
    def configure_optimizers(self):
        params = [p for p in self.model.parameters() if p.requires_grad]  # a frozen VGG16 is left out
        if self.cfg.optimizer == "adagrad":  # the paper (§4.1)
            optimizer = torch.optim.Adagrad(params, lr=self.cfg.lr)
        else:  # "adamw": faster progress in the few hundred steps a CPU sweep can afford
            # fused: one kernel for all parameters (on one CPU core 4 ms a step instead of 9-15 for the
            # small preset's ~1M parameters; benchmarks/bench_train_speed.py)
            fused = all(p.device.type in ("cpu", "cuda") and p.dtype == torch.float32 for p in params)
            optimizer = torch.optim.AdamW(params, lr=self.cfg.lr, weight_decay=self.cfg.weight_decay,
                                          fused=fused or None)
        cfg = self.cfg
        scheduler = torch.optim.lr_scheduler.LambdaLR(
            optimizer, lambda step: lr_factor(step, cfg.warmup_steps, cfg.lr_schedule, cfg.max_steps))
        return {"optimizer": optimizer, "lr_scheduler": {"scheduler": scheduler, "interval": "step", "frequency": 1}}


class CSVLogger(Logger):
    """Append-only CSV of logged metrics at `path` (one row per logged step; columns grow as needed).

    On resume, rows from steps after the resumed checkpoint (written by the killed run before it died)
    are dropped first, so the file reads like that of an uninterrupted run. Writes on rank zero only;
    each save rewrites the whole (small) file atomically.
    """

    FIRST = ["step", "epoch", "train_loss", "train_iou", "val_loss", "val_iou", "lr"]

    def __init__(self, path: str | os.PathLike):
        super().__init__()
        self.path = Path(path)
        self._rows: list[dict[str, Any]] = []
        self._pending: list[dict[str, Any]] = []

    @property
    def name(self) -> str:
        return "lego"

    @property
    def version(self) -> str:
        return "0"

    @property
    def save_dir(self) -> str:
        return str(self.path.parent)

    @rank_zero_only
    def log_hyperparams(self, params: Any, *args: Any, **kwargs: Any) -> None:
        pass  # config.json in the run folder holds the config

    @rank_zero_only
    def truncate_from(self, step: int) -> None:
        """Forget rows logged at `step` or later (a run resumed from a checkpoint at `step` re-logs them)."""
        rows = self._read()
        kept = [r for r in rows if r.get("step", "") == "" or int(float(r["step"])) < step]
        if len(kept) != len(rows):
            self._write(kept)

    @rank_zero_only
    def log_metrics(self, metrics: dict[str, float], step: int | None = None) -> None:
        row = {k: (v.item() if isinstance(v, torch.Tensor) else v) for k, v in metrics.items()}
        row["step"] = step
        self._pending.append(row)

    @rank_zero_only
    def save(self) -> None:
        if not self._pending:
            return
        rows = self._read() + self._pending
        self._pending = []
        self._write(rows)

    @rank_zero_only
    def finalize(self, status: str) -> None:
        self.save()

    def _read(self) -> list[dict[str, Any]]:
        if not self.path.is_file():
            return []
        with open(self.path, newline="") as f:
            return list(csv.DictReader(f))

    def _write(self, rows: list[dict[str, Any]]) -> None:
        keys = {k for r in rows for k in r}
        header = [k for k in self.FIRST if k in keys] + sorted(keys - set(self.FIRST))
        with atomic_path(self.path) as tmp, open(tmp, "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=header)
            writer.writeheader()
            writer.writerows(rows)


class ExportModel(pl.Callback):
    """Writes the plain-dict model checkpoint (model.pt) whenever Lightning writes a checkpoint, on rank zero."""

    def __init__(self, path: str | os.PathLike, cfg: LegoConfig, preset: str, commit: str):
        self.path, self.cfg, self.preset, self.commit = Path(path), cfg, preset, commit

    def on_save_checkpoint(self, trainer: pl.Trainer, pl_module: "LitLegoFormer", checkpoint: dict) -> None:
        if trainer.is_global_zero:
            from lego.checkpoint import save_model

            save_model(self.path, pl_module.delivered_model(), self.cfg, preset=self.preset, commit=self.commit,
                       global_step=int(trainer.global_step))


class AtomicCheckpointIO(TorchCheckpointIO):
    """Lightning's checkpoint writer, atomic (`lego.atomic.torch_save`): a run killed while it saves last.ckpt
    leaves the previous one whole, and a full disk is one line naming the file."""

    def save_checkpoint(self, checkpoint: dict[str, Any], path, storage_options: Any | None = None) -> None:
        if storage_options is not None:
            return super().save_checkpoint(checkpoint, path, storage_options)
        from lego.atomic import torch_save

        torch_save(checkpoint, path)


class SignalStop(pl.Callback):
    """Tells a `lego.stops.StopSignals` when the training loop runs (a signal then stops it after the current
    batch) and when it has ended (the final files are then written whatever comes)."""

    def __init__(self, stops):
        self.stops = stops

    def on_train_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        self.stops.trainer = trainer

    def on_train_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        self.stops.trainer = None
        self.stops.finishing = True

    def on_exception(self, trainer: pl.Trainer, pl_module: pl.LightningModule, exception: BaseException) -> None:
        self.stops.trainer = None
        self.stops.step = int(trainer.global_step)


class ProgressLines(pl.Callback):
    """Training progress for a log file or a pipe (where a redrawn bar is thousands of updates on one line): one
    line at every `lego.progress.LINE_PERCENT` percent of the run's steps, with the last logged loss, rank zero."""

    def __init__(self):
        self.lines = None

    def on_train_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        from lego.progress import Lines

        if not trainer.is_global_zero:
            return
        total = trainer.max_steps if trainer.max_steps > 0 else trainer.estimated_stepping_batches
        total = int(total) if total and total != float("inf") else None

        def loss() -> str:
            value = trainer.callback_metrics.get("train_loss")
            return f"train_loss {float(value):.4f}" if value is not None else ""

        self.lines = Lines(total=total, desc="train", unit="steps", initial=int(trainer.global_step), postfix=loss)

    def on_train_batch_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule, outputs: Any, batch: Any,
                           batch_idx: int) -> None:
        if self.lines is not None and trainer.global_step > self.lines.n:
            self.lines.update(int(trainer.global_step) - self.lines.n)


# ---------------------------------------------------------------------- data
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

    `stem` is a `lego.stem.PretrainedStem`. Batches are {"features" (b, v, c, h, w), "volume", "views",
    ids}, drawn by the same `ViewCountBatchSampler` with the same seeds as `LegoDataModule`'s, and
    with the same views per sample (see `lego.stem.FeatureDataset`): only where a split comes from
    differs. The test split is evaluated on images (`lego.evaluate`), through the model's own frozen stem.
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
        raise NotImplementedError("the test split is evaluated on images (lego.evaluate), not on cached features")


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
