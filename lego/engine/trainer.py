"""The Lightning Trainer that `lego.engine.train.fit` drives: its settings from a config, a filter for Lightning's noise,
the check that this machine can run those settings (made before any file of a run is written), and the C heap
setting of a training process (`keep_freed_memory`).
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import sys
import warnings
from pathlib import Path
from typing import Iterable

from lego.base.config import LegoConfig
from lego.base.errors import UsageError

# Lightning's messages that are noise for a student (each checked against pytorch-lightning 2.6).
NOISE = (
    r".*does not have many workers.*",
    r".*Checkpoint directory .* exists and is not empty.*",
    r".*is smaller than the logging interval.*",
    r".*GPU available but not used.*",
    r".*Tensor Cores.*float32_matmul_precision.*",
    r".*litlogger.*",
    r".*litmodels.*",
    r".*`isinstance\(treespec, LeafSpec\)` is deprecated.*",
    r".*Consider setting `persistent_workers=True`.*",
    r".*callbacks used to create the checkpoint need to be provided.*",  # --resume with another val_every_steps
    r".*The `srun` command is available on your system but is not used.*",  # on every machine with SLURM installed
)
QUIET_LOGGERS = ("pytorch_lightning.utilities.rank_zero", "lightning_fabric.utilities.seed",
                 "pytorch_lightning.accelerators.cuda", "lightning_fabric.utilities.distributed",
                 "pytorch_lightning.trainer.connectors.signal_connector")  # "Received SIGTERM": lego says it in one line


# How the C heap of a training process treats freed memory (glibc's malloc; the values computed do not change).
# A training step allocates and frees the same few-MiB tensors every step (the 32³ grids of a batch, their gradients).
# glibc serves each block above its mmap threshold with a fresh mmap and unmaps it at free, so every step the kernel
# zero-fills those pages again at their first touch: 0-5% of a `small` step on one CPU core at load ~5, 5-20% at
# load ~8 (measured A/B in separate processes, docs/benchmarks.md). `keep_freed_memory` raises the thresholds so freed blocks stay in the heap.
M_TRIM_THRESHOLD = -1  # glibc's mallopt parameters (malloc.h)
M_MMAP_THRESHOLD = -3
MMAP_BYTES = 32 << 20  # blocks up to this size come from the heap (glibc's largest mmap threshold on 64-bit)
TRIM_BYTES = 256 << 20  # free heap kept before glibc returns it to the system


@contextlib.contextmanager
def torch_threads(n: int, *, cfg: LegoConfig | None = None):
    """Torch's intra-op threads set to `n` inside, restored after: a cached stem or model is then the same bit for bit
    whoever makes it (lego.compute.versions.STEM_THREADS, TRAIN_THREADS). Left alone for a training on a GPU
    (cfg's accelerator is not "cpu" and CUDA is there), whose CPU threads only feed it."""
    import torch

    on_gpu = cfg is not None and cfg.accelerator != "cpu" and torch.cuda.is_available()
    before = torch.get_num_threads()
    if not on_gpu:
        torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def keep_freed_memory() -> bool:
    """Keep freed blocks in the heap for reuse (glibc on Linux; elsewhere nothing). True if the setting took."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):  # not glibc (musl has no mallopt)
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    took_mmap = mallopt(M_MMAP_THRESHOLD, MMAP_BYTES) == 1
    took_trim = mallopt(M_TRIM_THRESHOLD, TRIM_BYTES) == 1
    return took_mmap and took_trim


@contextlib.contextmanager
def quiet_lightning():
    """Silence Lightning's known noise (GPU/TPU availability lines, tips, few-workers hints); keep real warnings."""
    levels = {name: logging.getLogger(name).level for name in QUIET_LOGGERS}
    with warnings.catch_warnings():
        for pattern in NOISE:
            warnings.filterwarnings("ignore", message=pattern)
        for name in QUIET_LOGGERS:
            logging.getLogger(name).setLevel(logging.WARNING)
        try:
            yield
        finally:
            for name, level in levels.items():
                logging.getLogger(name).setLevel(level)


def deterministic(cfg: LegoConfig) -> bool:
    """deterministic=True on CPU (where every op we use supports it); off on GPUs, for speed."""
    import torch

    if cfg.accelerator == "cpu":
        return True
    return not (cfg.accelerator in ("auto", "gpu", "cuda") and torch.cuda.is_available())


def devices_arg(value: str):
    """`devices` as Lightning takes it: "auto", a count or a comma-separated list of ids."""
    return int(value) if value.lstrip("-").isdigit() else value


# A training saves checkpoints/last.ckpt every this many seconds of wall time (`lego.engine.callbacks.PeriodicCheckpoint`),
# besides every val_every_steps steps: a stop (preemption, a time limit) loses minutes, not the run. A `small` save
# takes a fraction of a second, and saving never takes more than a fiftieth of the training's time.
CHECKPOINT_EVERY_S = 120.0


def build_trainer(cfg: LegoConfig, run_dir: Path, *, callbacks: Iterable = (), progress: bool = True,
                  model_summary: bool = True, checkpoint_every_s: float = CHECKPOINT_EVERY_S):
    """The Trainer `fit` uses (and its CSV logger), exposed for notebooks that want to drive it themselves.
    progress: Lightning's bar on a terminal; elsewhere (a log file, a pipe) a line every few percent
    (`lego.engine.callbacks.ProgressLines`). checkpoint_every_s: the periodic checkpoint's interval."""
    import pytorch_lightning as pl
    from pytorch_lightning.callbacks import ModelCheckpoint

    from lego.base.progress import is_terminal
    from lego.engine.callbacks import AtomicCheckpointIO, CSVLogger, PeriodicCheckpoint

    callbacks = [*callbacks, PeriodicCheckpoint(run_dir / "checkpoints" / "last.ckpt", checkpoint_every_s)]
    if progress and not is_terminal():  # a log file or a pipe: a line every few percent, not a redrawn bar
        from lego.engine.callbacks import ProgressLines

        callbacks.append(ProgressLines())
        progress = False
    ckpt = ModelCheckpoint(dirpath=run_dir / "checkpoints", filename="step{step}", save_last=True, save_top_k=0,
                           every_n_train_steps=max(1, cfg.val_every_steps), save_on_train_epoch_end=False)
    logger = CSVLogger(run_dir / "metrics.csv")
    # checkpoints written atomically where Lightning's own writer saves them (not DeepSpeed's, FSDP's sharded ones)
    plugins = [AtomicCheckpointIO()] if cfg.strategy == "auto" or cfg.strategy.startswith(("ddp", "single")) else []
    trainer = pl.Trainer(
        accelerator=cfg.accelerator, devices=devices_arg(cfg.devices), num_nodes=cfg.num_nodes, strategy=cfg.strategy,
        precision=cfg.precision, max_steps=cfg.max_steps, max_epochs=cfg.max_epochs,
        val_check_interval=max(1, cfg.val_every_steps), check_val_every_n_epoch=None, num_sanity_val_steps=0,
        log_every_n_steps=max(1, cfg.log_every_steps), deterministic=deterministic(cfg),
        callbacks=[ckpt, *callbacks], logger=logger, default_root_dir=str(run_dir),
        enable_progress_bar=progress, enable_model_summary=model_summary,
        use_distributed_sampler=False,  # lego.data's batch sampler shards itself across ranks
        plugins=plugins,
    )
    return trainer, logger


def check_trainer_settings(cfg: LegoConfig) -> None:
    """UsageError unless this machine can run the Trainer's settings (a GPU, DeepSpeed, ...)."""
    import pytorch_lightning as pl
    from lightning_fabric.utilities.exceptions import MisconfigurationException

    try:
        with quiet_lightning():
            pl.Trainer(accelerator=cfg.accelerator, devices=devices_arg(cfg.devices), num_nodes=cfg.num_nodes,
                       strategy=cfg.strategy, precision=cfg.precision, logger=False, enable_checkpointing=False,
                       enable_progress_bar=False, enable_model_summary=False)
    except (MisconfigurationException, ValueError, ImportError, RuntimeError) as err:
        why = (str(err).strip().splitlines() or [type(err).__name__])[0][:200]
        raise UsageError(f"config fields accelerator={cfg.accelerator!r}, devices={cfg.devices!r}, strategy="
                         f"{cfg.strategy!r}, precision={cfg.precision!r}: not usable on this machine ({why}); "
                         "expected settings it supports, e.g. --set accelerator=cpu") from None
