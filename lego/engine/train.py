"""Training: a Lightning Trainer around `lego.engine.lit.LitLegoFormer`, writing one run folder.

RUN_DIR after `fit(cfg, data_root, RUN_DIR)`:
    config.json             the resolved config, the preset, the git commit, the data root
    metrics.csv             one row per logged step: step, epoch, train_loss, train_iou, lr, val_loss, val_iou
    checkpoints/last.ckpt   the Lightning checkpoint (weights, optimizer, loop and data-loader state) that
                            `resume=True` (`--resume`) continues from; saved every cfg.val_every_steps
                            training steps, every couple of minutes of training (`checkpoint_every_s`,
                            lego.engine.trainer.CHECKPOINT_EVERY_S) and at the end
    model.pt                the trained model as a plain dict (`lego.engine.checkpoint.load_model`), written at each
                            checkpoint and at the end; only the one written at the end has "finished": True

Reproducibility: `seed_everything(cfg.seed, workers=True)` seeds every rank (Lightning adds the rank to the
worker seeds); the model's own randomness (dropout) is reseeded at every step from (seed, step, rank), so
a resumed run continues with the same random numbers; `deterministic=True` on CPU. Resuming mid-epoch is
exact when the training DataLoader is stateful (`state_dict` / `load_state_dict`), which Lightning saves
in last.ckpt.

Checks first: every check that can fail (the mode, the resumed checkpoint and its config, the Trainer's
settings, the data down to each file of the train and val splits) runs before any file of RUN_DIR changes,
and RUN_DIR/.lock is held for the run's life, so a second `train` of the folder is refused (`lego.engine.run_folder`).

Stops: SIGINT (Ctrl-C) and SIGTERM (kill, SLURM's time limit or preemption, scancel) end training after the
current batch; `fit` then raises `lego.base.errors.Interrupted` (exit status 130 / 143), never returns (`lego.engine.stops`).

Multi-GPU / multi-node: `--set accelerator=gpu --set devices=4 --set strategy=ddp [--set num_nodes=2]`.
Checkpoints, model.pt, config.json and metrics.csv are written by rank zero only; validation metrics
are reduced across ranks.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Iterable

from lego.base import atomic
from lego.base.config import LegoConfig
from lego.base.errors import UsageError
from lego.data.layout import check_data_root  # noqa: F401  (callers import it from here)
from lego.engine.trainer import (  # noqa: F401  (build_trainer: for notebooks)
    CHECKPOINT_EVERY_S,
    build_trainer,
    keep_freed_memory,
    quiet_lightning,
)


def fit(cfg: LegoConfig, data_root: str | os.PathLike, out_dir: str | os.PathLike, resume: bool = False, *,
        preset: str = "custom", datamodule=None, callbacks: Iterable = (), progress: bool = True,
        model_summary: bool = True, stem=None, overwrite: bool = False,
        checkpoint_every_s: float = CHECKPOINT_EVERY_S) -> Path:
    """Train LegoFormer on the dataset at `data_root`, writing the run folder `out_dir` (see the module
    docstring). Returns the path of the plain model checkpoint (out_dir/model.pt).

    resume=True continues from out_dir/checkpoints/last.ckpt with the checkpoint's config (max_steps/max_epochs
    and the hardware and logging fields may change). A folder holding a run (model.pt, config.json, metrics.csv
    or checkpoints/) is refused unless resume=True, or overwrite=True, which removes those files once every check
    has passed. `datamodule` replaces `LegoDataModule(cfg, data_root)` (tests); `callbacks` are added to the
    Trainer's. Raises NonFiniteLossError when the loss turns NaN/inf; UsageError/DataError on bad input (a train
    split that gives some process no batch, a view count above the renderings per object, an unreadable file
    included) and Busy when another process holds the folder, before anything is written (`lego.engine.run_folder`).

    cfg.stem == "pretrained": `stem` is the dataset's pretrained stem (a `lego.engine.stem.PretrainedStem`; fit is the
    training loop only, so the caller makes or finds it: `lego.engine.stem.fit_with_stem` does both), loaded into the
    model and frozen; training runs on its cached features (`lego.engine.datamodules.FeatureDataModule`); model.pt holds the
    stem, so it evaluates on images.

    checkpoint_every_s: checkpoints/last.ckpt (and model.pt) are also saved after the first batch that ends this many
    seconds of wall time after the last save (`lego.engine.callbacks.PeriodicCheckpoint`), so a stopped run resumes
    from minutes ago, whatever val_every_steps is; 0 saves after every batch (tests).

    SIGINT (Ctrl-C) or SIGTERM (kill, SLURM) stops training after the current batch (`lego.engine.stops`) and raises
    `lego.base.errors.Interrupted` (exit status 130 / 143) naming the step and the last checkpoint: fit never
    returns from a stopped run, and the final model.pt (the one with "finished": True) is not written.
    """
    from lego.engine.stops import StopSignals

    with StopSignals() as stops:
        try:
            return _fit(cfg, data_root, out_dir, resume, preset=preset, datamodule=datamodule, callbacks=callbacks,
                        progress=progress, model_summary=model_summary, stem=stem, overwrite=overwrite,
                        stops=stops, checkpoint_every_s=checkpoint_every_s)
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
    """The `Interrupted` error of a training that `stops` (a `lego.engine.stops.StopSignals`) stopped."""
    import signal

    from lego.base.errors import Interrupted

    signum = stops.signum if stops.signum is not None else signal.SIGTERM  # Lightning's own SIGTERM handler
    name = signal.Signals(signum).name
    if not stops.changed:
        return Interrupted(f"interrupted by {name} before training started; {run_dir} is as it was", signum=signum,
                           changed=False)
    where = f" at step {stops.step}" if stops.step is not None else " before the first step"
    last = run_dir / "checkpoints" / "last.ckpt"
    if not last.is_file():
        return Interrupted(f"interrupted by {name}{where}, before the first checkpoint (written every "
                           f"val_every_steps={cfg.val_every_steps} steps and every {CHECKPOINT_EVERY_S:.0f} s of "
                           "training): nothing to resume", signum=signum,
                           step=stops.step)
    step = last_checkpoint_step(last)
    return Interrupted(f"interrupted by {name}{where}; the last checkpoint is {last}"
                       + (f" (step {step})" if step is not None else "") + ", which resume=True (`train --resume`) "
                       "continues", signum=signum, step=stops.step, checkpoint=last, checkpoint_step=step)


def _fit(cfg: LegoConfig, data_root, out_dir, resume: bool, *, preset: str, datamodule, callbacks, progress: bool,
         model_summary: bool, stem, overwrite: bool, stops, checkpoint_every_s: float) -> Path:
    """`fit` inside its signal handling (`stops`)."""
    import pytorch_lightning as pl
    from pytorch_lightning.utilities import rank_zero_only

    from lego.engine.callbacks import ExportModel, SignalStop
    from lego.engine.checkpoint import git_commit, save_model
    from lego.engine.datamodules import ResumableDataModule
    from lego.engine.lit import LitLegoFormer
    from lego.engine.run_folder import check_data, prepare_run

    keep_freed_memory()  # a step's grids are reused from the heap, not mapped anew (lego.engine.trainer; same values)
    run = prepare_run(cfg, data_root, out_dir, resume=resume, overwrite=overwrite, datamodule=datamodule)
    run_dir, last = run.path, run.last
    if cfg.stem == "pretrained" and stem is None:
        raise UsageError("config field stem='pretrained': fit needs the dataset's pretrained stem "
                         "(expected stem=lego.engine.stem.ensure_stem(...); lego.engine.stem.fit_with_stem makes or finds it)")
    if cfg.stem != "pretrained":
        stem = None
    if datamodule is None:
        from lego.engine.datamodules import FeatureDataModule, LegoDataModule

        datamodule = LegoDataModule(cfg, data_root) if stem is None else FeatureDataModule(cfg, stem)
    check_data(datamodule)  # every file of the train and val splits, before the folder changes
    commit = git_commit()
    with run.locked():  # RUN_DIR/.lock until fit ends: a second `train` of this folder is refused
        with stops.hold():  # a signal waits until the old run is gone and config.json is whole
            stops.changed = True
            if overwrite and run.held:  # every check has passed: only now remove the old run
                import shutil

                for name in run.held:
                    if (run_dir / name).is_dir():
                        shutil.rmtree(run_dir / name)
                    else:
                        (run_dir / name).unlink()
            if rank_zero_only.rank == 0:
                record = {"preset": preset, "git_commit": commit, "data_root": str(data_root), "config": cfg.to_dict()}
                if stem is not None:
                    record["stem"] = {"key": stem.key, "folder": str(stem.folder), "stem_hash": stem.stem_hash}
                atomic.write_json(run_dir / "config.json", record)
        with quiet_lightning():
            pl.seed_everything(cfg.seed, workers=True)
            export = ExportModel(run_dir / "model.pt", cfg, preset, commit)
            trainer, logger = build_trainer(cfg, run_dir, callbacks=[export, SignalStop(stops), *callbacks],
                                            progress=progress, model_summary=model_summary,
                                            checkpoint_every_s=checkpoint_every_s)
            lit = LitLegoFormer(cfg, preset=preset)
            if stem is not None:
                lit.model.embedding.load_stem(stem.state_dict())  # frozen (requires_grad False, eval mode)
            if resume:  # rows the stopped run logged after its checkpoint are logged again
                logger.truncate_from(run.resume_step)
            trainer.fit(lit, datamodule=ResumableDataModule(datamodule), ckpt_path=str(last) if resume else None,
                        weights_only=True)
            stops.finishing = True  # the loop has ended: a signal now waits for these two files; the run is finished
            trainer.save_checkpoint(last, weights_only=False)  # the state at the end, for a later --resume
            if trainer.is_global_zero:
                save_model(run_dir / "model.pt", lit.delivered_model(), cfg, preset=preset, commit=commit,
                           global_step=int(trainer.global_step), finished=True)
    return run_dir / "model.pt"
