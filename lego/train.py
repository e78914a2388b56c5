"""Training: a Lightning Trainer around `lego.lit.LitLegoFormer`, writing one run folder.

RUN_DIR after `fit(cfg, data_root, RUN_DIR)`:
    config.json             the resolved config, the preset, the git commit, the data root
    metrics.csv             one row per logged step: step, epoch, train_loss, train_iou, lr, val_loss, val_iou
    checkpoints/last.ckpt   the Lightning checkpoint (weights, optimizer, loop and data-loader state) that
                            `resume=True` (`--resume`) continues from; saved every cfg.val_every_steps
                            training steps and at the end
    model.pt                the trained model as a plain dict (`lego.checkpoint.load_model`), written at each
                            checkpoint and at the end; only the one written at the end has "finished": True

Reproducibility: `seed_everything(cfg.seed, workers=True)` seeds every rank (Lightning adds the rank to the
worker seeds); the model's own randomness (dropout) is reseeded at every step from (seed, step, rank), so
a resumed run continues with the same random numbers; `deterministic=True` on CPU. Resuming mid-epoch is
exact when the training DataLoader is stateful (`state_dict` / `load_state_dict`), which Lightning saves
in last.ckpt.

Stops: SIGINT (Ctrl-C) and SIGTERM (kill, SLURM's time limit or preemption, scancel) end training after the
current batch; `fit` then raises `lego.errors.Interrupted` (exit status 130 / 143), never returns (`lego.stops`).

Multi-GPU / multi-node: `--set accelerator=gpu --set devices=4 --set strategy=ddp [--set num_nodes=2]`.
Checkpoints, model.pt, config.json and metrics.csv are written by rank zero only; validation metrics
are reduced across ranks.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import warnings
from pathlib import Path
from typing import Iterable

from lego import atomic
from lego.config import LegoConfig, resumable_fields
from lego.errors import DataError, UsageError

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
)
QUIET_LOGGERS = ("pytorch_lightning.utilities.rank_zero", "lightning_fabric.utilities.seed",
                 "pytorch_lightning.accelerators.cuda", "lightning_fabric.utilities.distributed",
                 "pytorch_lightning.trainer.connectors.signal_connector")  # "Received SIGTERM": lego says it in one line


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


def check_data_root(root: str | os.PathLike) -> Path:
    """DataError unless `root` looks like a dataset in the 3D-R2N2 layout."""
    from lego.data.taxonomy import TAXONOMY_FILE

    root = Path(root)
    if not root.is_dir():
        raise DataError(f"{root}: data root is not a folder (expected a dataset in the 3D-R2N2 layout, "
                        "e.g. made by `python -m lego data synth`)")
    for need in (TAXONOMY_FILE, "ShapeNetRendering", "ShapeNetVox32"):
        if not (root / need).exists():
            raise DataError(f"{root}: not a dataset, {need} is missing (expected {TAXONOMY_FILE}, "
                            "ShapeNetRendering/ and ShapeNetVox32/)")
    return root


def _check_resume(run_dir: Path, cfg: LegoConfig) -> None:
    saved_path = run_dir / "config.json"
    if not saved_path.is_file():
        return
    try:
        saved = json.loads(saved_path.read_text())["config"]
    except (OSError, ValueError, KeyError) as err:
        raise DataError(f"{saved_path}: cannot read the run's config ({err}); expected the file `train` wrote")
    now = cfg.to_dict()
    may_change = resumable_fields()
    for key in sorted(set(saved) | set(now)):
        if key not in may_change and saved.get(key) != now.get(key):
            raise UsageError(f"--resume: config field {key}={now.get(key)!r} differs from {saved.get(key)!r} in "
                             f"{saved_path}; expected the run's own config (only {', '.join(sorted(may_change))} "
                             "may change)")


def _deterministic(cfg: LegoConfig) -> bool:
    """deterministic=True on CPU (where every op we use supports it); off on GPUs, for speed."""
    import torch

    if cfg.accelerator == "cpu":
        return True
    return not (cfg.accelerator in ("auto", "gpu", "cuda") and torch.cuda.is_available())


def _devices(value: str):
    """`devices` as Lightning takes it: "auto", a count or a comma-separated list of ids."""
    return int(value) if value.lstrip("-").isdigit() else value


def build_trainer(cfg: LegoConfig, run_dir: Path, *, callbacks: Iterable = (), progress: bool = True,
                  model_summary: bool = True):
    """The Trainer `fit` uses (and its CSV logger), exposed for notebooks that want to drive it themselves."""
    import pytorch_lightning as pl
    from pytorch_lightning.callbacks import ModelCheckpoint

    from lego.lit import CSVLogger

    ckpt = ModelCheckpoint(dirpath=run_dir / "checkpoints", filename="step{step}", save_last=True, save_top_k=0,
                           every_n_train_steps=max(1, cfg.val_every_steps), save_on_train_epoch_end=False)
    logger = CSVLogger(run_dir / "metrics.csv")
    trainer = pl.Trainer(
        accelerator=cfg.accelerator, devices=_devices(cfg.devices), num_nodes=cfg.num_nodes, strategy=cfg.strategy,
        precision=cfg.precision, max_steps=cfg.max_steps, max_epochs=cfg.max_epochs,
        val_check_interval=max(1, cfg.val_every_steps), check_val_every_n_epoch=None, num_sanity_val_steps=0,
        log_every_n_steps=max(1, cfg.log_every_steps), deterministic=_deterministic(cfg),
        callbacks=[ckpt, *callbacks], logger=logger, default_root_dir=str(run_dir),
        enable_progress_bar=progress, enable_model_summary=model_summary,
        use_distributed_sampler=False,  # lego.data's batch sampler shards itself across ranks
    )
    return trainer, logger


def fit(cfg: LegoConfig, data_root: str | os.PathLike, out_dir: str | os.PathLike, resume: bool = False, *,
        preset: str = "custom", datamodule=None, callbacks: Iterable = (), progress: bool = True,
        model_summary: bool = True, stem_cache: str | os.PathLike | None = None, overwrite: bool = False) -> Path:
    """Train LegoFormer on the dataset at `data_root`, writing the run folder `out_dir` (see the module
    docstring). Returns the path of the plain model checkpoint (out_dir/model.pt).

    resume=True continues from out_dir/checkpoints/last.ckpt with the same config (max_steps/max_epochs
    may be raised). A folder holding a run (model.pt, config.json, metrics.csv or checkpoints/) is refused
    unless resume=True, or overwrite=True, which removes those files once every check has passed.
    `datamodule` replaces `LegoDataModule(cfg, data_root)` (tests); `callbacks` are added to the Trainer's.
    Raises NonFiniteLossError when the loss turns NaN/inf, UsageError/DataError on bad input (a train split
    that gives some process no batch included), before anything is written.

    cfg.stem == "pretrained": the dataset's pretrained stem is made or reused first (`lego.stem.ensure_stem`,
    cached under `stem_cache`, default runs/stems), loaded into the model and frozen, and training runs on
    its cached features (`lego.lit.FeatureDataModule`); model.pt holds the stem, so it evaluates on images.

    SIGINT (Ctrl-C) or SIGTERM (kill, SLURM) stops training after the current batch (`lego.stops`) and raises
    `lego.errors.Interrupted` (exit status 130 / 143) naming the step and the last checkpoint: fit never
    returns from a stopped run, and the final model.pt (the one with "finished": True) is not written.
    """
    from lego.stops import StopSignals

    with StopSignals() as stops:
        try:
            return _fit(cfg, data_root, out_dir, resume, preset=preset, datamodule=datamodule, callbacks=callbacks,
                        progress=progress, model_summary=model_summary, stem_cache=stem_cache, overwrite=overwrite,
                        stops=stops)
        except BaseException as err:
            from pytorch_lightning.utilities.exceptions import SIGTERMException

            if stops.signum is None and not isinstance(err, SIGTERMException):
                raise
            raise interrupted(stops, Path(out_dir), cfg) from None


def last_checkpoint_step(path: str | os.PathLike) -> int | None:
    """The global step of a Lightning checkpoint (None when it is missing or unreadable)."""
    import torch

    try:
        return int(torch.load(path, map_location="cpu", weights_only=True, mmap=True)["global_step"])
    except Exception:  # a courtesy for messages: whoever resumes reads the file properly
        return None


def interrupted(stops, run_dir: Path, cfg: LegoConfig):
    """The `Interrupted` error of a training that `stops` (a `lego.stops.StopSignals`) stopped."""
    import signal

    from lego.errors import Interrupted

    signum = stops.signum if stops.signum is not None else signal.SIGTERM  # Lightning's own SIGTERM handler
    name = signal.Signals(signum).name
    if not stops.changed:
        return Interrupted(f"interrupted by {name} before training started; {run_dir} is as it was", signum=signum,
                           changed=False)
    where = f" at step {stops.step}" if stops.step is not None else " before the first step"
    last = run_dir / "checkpoints" / "last.ckpt"
    if not last.is_file():
        return Interrupted(f"interrupted by {name}{where}, before the first checkpoint (written every "
                           f"val_every_steps={cfg.val_every_steps} steps): nothing to resume", signum=signum,
                           step=stops.step)
    step = last_checkpoint_step(last)
    return Interrupted(f"interrupted by {name}{where}; the last checkpoint is {last}"
                       + (f" (step {step})" if step is not None else "") + ", which resume=True (`train --resume`) "
                       "continues", signum=signum, step=stops.step, checkpoint=last, checkpoint_step=step)


def _fit(cfg: LegoConfig, data_root, out_dir, resume: bool, *, preset: str, datamodule, callbacks, progress: bool,
         model_summary: bool, stem_cache, overwrite: bool, stops) -> Path:
    """`fit` inside its signal handling (`stops`)."""
    import pytorch_lightning as pl
    import torch
    from pytorch_lightning.utilities import rank_zero_only

    from lego.checkpoint import git_commit, save_model
    from lego.lit import ExportModel, LitLegoFormer, ResumableDataModule, SignalStop

    cfg.validate()
    run_dir = Path(out_dir)
    last = run_dir / "checkpoints" / "last.ckpt"
    if resume and overwrite:
        raise UsageError("--resume with --overwrite: expected one of them (continue the run, or replace it)")
    if resume and not last.is_file():
        raise UsageError(f"--resume: {last} not found (expected the run folder of an earlier `train`)")
    # a run's files (rank zero only: under DDP the other ranks start once rank zero has written config.json)
    held = [name for name in ("model.pt", "config.json", "metrics.csv", "checkpoints")
            if (run_dir / name).exists()] if rank_zero_only.rank == 0 else []
    if not resume and held and not overwrite:
        raise UsageError(f"{run_dir}: already holds a run ({', '.join(held)}); expected --resume to continue it, "
                         "--overwrite to replace it, or a new --out folder")
    if rank_zero_only.rank == 0:  # this machine can run the Trainer's settings (a GPU, DeepSpeed, ...), before any file
        from lightning_fabric.utilities.exceptions import MisconfigurationException

        try:
            with quiet_lightning():
                pl.Trainer(accelerator=cfg.accelerator, devices=_devices(cfg.devices), num_nodes=cfg.num_nodes,
                           strategy=cfg.strategy, precision=cfg.precision, logger=False, enable_checkpointing=False,
                           enable_progress_bar=False, enable_model_summary=False)
        except (MisconfigurationException, ValueError, ImportError, RuntimeError) as err:
            why = (str(err).strip().splitlines() or [type(err).__name__])[0][:200]
            raise UsageError(f"config fields accelerator={cfg.accelerator!r}, devices={cfg.devices!r}, strategy="
                             f"{cfg.strategy!r}, precision={cfg.precision!r}: not usable on this machine ({why}); "
                             "expected settings it supports, e.g. --set accelerator=cpu") from None
    if resume:
        from lego.checkpoint import read_checkpoint

        if read_checkpoint(last)["format"] != "lightning":  # a corrupt last.ckpt is one line naming it, too
            raise DataError(f"{last}: a plain model checkpoint, not a training checkpoint (no optimizer or loop "
                            "state to resume); expected the last.ckpt that `train` writes")
        _check_resume(run_dir, cfg)
    if datamodule is None:  # an epoch without a batch would "train" 0 steps and save an untrained model
        from lego.config import device_count
        from lego.data.shapenet import check_train_batches

        check_data_root(data_root)
        devices = device_count(cfg.devices)
        if devices is None:  # "auto" or "-1": every GPU when training runs on GPUs, else one process
            on_gpu = cfg.accelerator in ("auto", "gpu", "cuda") and torch.cuda.is_available()
            devices = torch.cuda.device_count() if on_gpu else 1
        check_train_batches(data_root, cfg.batch_size, devices * cfg.num_nodes)
    stem = None
    if cfg.stem == "pretrained":
        from lego.stem import ensure_stem

        stem = ensure_stem(cfg, data_root, stem_cache, preset=preset, progress=progress)
    if datamodule is None:
        from lego.lit import FeatureDataModule, LegoDataModule

        check_data_root(data_root)
        datamodule = LegoDataModule(cfg, data_root) if stem is None else FeatureDataModule(cfg, stem)
    commit = git_commit()
    with stops.hold():  # a signal waits until the old run is gone and config.json is whole
        stops.changed = True
        if overwrite and held:  # every check has passed: only now remove the old run, so nothing is appended to it
            import shutil

            for name in held:
                if (run_dir / name).is_dir():
                    shutil.rmtree(run_dir / name)
                else:
                    (run_dir / name).unlink()
        if rank_zero_only.rank == 0:
            run_dir.mkdir(parents=True, exist_ok=True)
            record = {"preset": preset, "git_commit": commit, "data_root": str(data_root), "config": cfg.to_dict()}
            if stem is not None:
                record["stem"] = {"key": stem.key, "folder": str(stem.folder), "stem_hash": stem.stem_hash}
            atomic.write_json(run_dir / "config.json", record)
    with quiet_lightning():
        pl.seed_everything(cfg.seed, workers=True)
        export = ExportModel(run_dir / "model.pt", cfg, preset, commit)
        trainer, logger = build_trainer(cfg, run_dir, callbacks=[export, SignalStop(stops), *callbacks],
                                        progress=progress, model_summary=model_summary)
        lit = LitLegoFormer(cfg, preset=preset)
        if stem is not None:
            lit.model.embedding.load_stem(stem.state_dict())  # frozen (requires_grad False, eval mode)
        if resume:
            step = torch.load(last, map_location="cpu", weights_only=True).get("global_step", 0)
            logger.truncate_from(int(step))
        trainer.fit(lit, datamodule=ResumableDataModule(datamodule), ckpt_path=str(last) if resume else None, weights_only=True)
        stops.finishing = True  # the loop has ended: a signal now waits for these two files, and the run is finished
        trainer.save_checkpoint(last, weights_only=False)  # the state at the end, for a later --resume
        if trainer.is_global_zero:
            save_model(run_dir / "model.pt", lit.delivered_model(), cfg, preset=preset, commit=commit,
                       global_step=int(trainer.global_step), finished=True)
    return run_dir / "model.pt"
