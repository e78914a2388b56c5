"""The Lightning callbacks and logger of a training run.

`CSVLogger` appends one row per logged step to RUN_DIR/metrics.csv and survives `--resume` (Lightning's
own CSV logger deletes an existing metrics.csv); `ExportModel` writes model.pt at each checkpoint;
`AtomicCheckpointIO` writes Lightning's checkpoints atomically; `PeriodicCheckpoint` saves one every few minutes of
training; `SignalStop` tells `lego.engine.stops`
when the loop runs; `ProgressLines` prints progress a log file can hold.
"""

from __future__ import annotations

import csv
import os
import time
from pathlib import Path
from typing import Any

import pytorch_lightning as pl
import torch
from pytorch_lightning.loggers import Logger
from pytorch_lightning.plugins import TorchCheckpointIO
from pytorch_lightning.utilities import rank_zero_only

from lego.base.atomic import atomic_path
from lego.base.config import LegoConfig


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

    def on_save_checkpoint(self, trainer: pl.Trainer, pl_module: pl.LightningModule, checkpoint: dict) -> None:
        if trainer.is_global_zero:
            from lego.engine.checkpoint import save_model

            save_model(self.path, pl_module.delivered_model(), self.cfg, preset=self.preset, commit=self.commit,
                       global_step=int(trainer.global_step))


class AtomicCheckpointIO(TorchCheckpointIO):
    """Lightning's checkpoint writer, atomic (`lego.base.atomic.torch_save`): a run killed while it saves last.ckpt
    leaves the previous one whole, and a full disk is one line naming the file."""

    def save_checkpoint(self, checkpoint: dict[str, Any], path, storage_options: Any | None = None) -> None:
        if storage_options is not None:
            return super().save_checkpoint(checkpoint, path, storage_options)
        from lego.base.atomic import torch_save

        torch_save(checkpoint, path)


class PeriodicCheckpoint(pl.Callback):
    """Saves checkpoints/last.ckpt (and, through `ExportModel`, model.pt) after the first training batch that ends
    `every_s` seconds of wall time or more after the last save (or the start), so a stopped training loses about
    that much, whatever val_every_steps is (the `small` preset validates only at its end). Saving stays below
    1 / SAVE_SHARE of the training's time: after a save of d seconds the next waits max(every_s, SAVE_SHARE * d);
    every_s=0 saves after every batch.
    Resuming from it is exact: it is saved where Lightning's own step checkpoints are, at the end of a batch.
    Rank zero decides, every rank saves (`trainer.save_checkpoint` is collective)."""

    SAVE_SHARE = 50

    def __init__(self, path: str | os.PathLike, every_s: float):
        self.path, self.every_s = Path(path), float(every_s)
        self.interval = self.every_s
        self.last_save: float | None = None

    def on_train_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        self.last_save = time.monotonic()

    def on_train_batch_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule, outputs: Any, batch: Any,
                           batch_idx: int) -> None:
        due = self.last_save is None or time.monotonic() - self.last_save >= self.interval
        if trainer.world_size > 1:
            due = bool(trainer.strategy.broadcast(due))
        if due:
            start = time.monotonic()
            trainer.save_checkpoint(self.path, weights_only=False)
            self.last_save = time.monotonic()
            if self.every_s > 0:  # 0: after every batch (tests)
                self.interval = max(self.every_s, self.SAVE_SHARE * (self.last_save - start))


class SignalStop(pl.Callback):
    """Tells a `lego.engine.stops.StopSignals` when the training loop runs (a signal then stops it after the current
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
    line at every `lego.base.progress.LINE_PERCENT` percent of the run's steps, with the last logged loss, rank zero."""

    def __init__(self):
        self.lines = None

    def on_train_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        from lego.base.progress import Lines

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
