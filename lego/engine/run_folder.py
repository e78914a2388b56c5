"""The one place that checks a run folder, its config and its data before any file of the run changes, and the
lock that holds the folder for the run's life.

`lego.engine.train.fit` (so `train`, `stem`, `lego.jobs.model_cache` and `lego.engine.stem`: every writer of a run folder) goes
through here first. The checks, none of which writes in the run folder:
  `prepare_run`
    1. the config: valid, a model whose weights fit in memory, the ImageNet weights at hand for
       pretrained_backbone (downloaded into the torch hub cache if missing); the mode: --resume needs
       RUN_DIR/checkpoints/last.ckpt; a folder holding a run (`RUN_FILES`) needs --resume or --overwrite; a
       folder whose lock another process holds is refused (`lego.base.errors.Busy`);
    2. --resume: last.ckpt is a training checkpoint whose config is valid and whose weights fit it, and the
       requested config equals the checkpoint's in every field that may not change on resume
       (`lego.base.config.resumable_fields`): the checkpoint is the truth, not config.json;
    3. the Trainer's settings (accelerator, devices, strategy, precision) run on this machine;
    4. the data: a dataset root; every model listed once (no train object in val or test); enough train
       objects for a batch per process; the view counts (train_views, val_views) within the renderings per
       object; n_vox equal to the voxel files' grid;
  `check_data` (once the datamodule exists)
    5. every rendering and voxel file of the train and val splits usable: decoded in full when a split is
       cached in memory (`lego.engine.datamodules.LegoDataModule.setup`, whose work training then reuses), headers otherwise.
Then `RunFolder.locked()` takes RUN_DIR/.lock (fcntl.flock, exclusive, never waiting: a second `train` of the
same folder is refused, `Busy`, exit status 1) and checks that the folder still holds what was checked; it is
held until fit ends. Only inside it does fit remove an old run (--overwrite) and write config.json. The
kernel releases the lock when its holder dies, so a killed run never leaves a stale lock. A write that finds no
room (`lego.base.errors.WriteError`: a full disk, a quota) removes the files of a new run, so the same command
works once there is room; a resumed run keeps its last.ckpt, whole (each write is atomic), to resume again.
"""

from __future__ import annotations

import contextlib
import os
import shutil
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from lego.base import atomic
from lego.base.config import LegoConfig, resumable_fields
from lego.base.errors import Busy, DataError, UsageError, WriteError

RUN_FILES = ("model.pt", "config.json", "metrics.csv", "checkpoints")  # what makes a folder hold a run
LOCK_FILE = ".lock"


@dataclass
class RunFolder:
    """A run folder that passed `prepare_run`: what it held then, and (resume) its checkpoint's step."""

    path: Path
    held: tuple[str, ...]
    resume_step: int | None = None
    rank_zero: bool = True
    _last_stat: tuple[int, int] | None = field(default=None, repr=False)

    @property
    def last(self) -> Path:
        return self.path / "checkpoints" / "last.ckpt"

    @contextlib.contextmanager
    def locked(self):
        """Hold RUN_DIR/.lock for the block (rank zero; the folder is created here), after checking that the
        folder still holds what `prepare_run` checked. Busy when another process holds it."""
        if not self.rank_zero:  # under DDP rank zero holds the folder for every rank
            yield self
            return
        self.path.mkdir(parents=True, exist_ok=True)
        lock = self.path / LOCK_FILE
        handle = atomic.try_lock(lock)
        if handle is None:
            raise _busy(self.path)
        try:
            if _held(self.path) != self.held or _stat(self.last) != self._last_stat:
                raise UsageError(f"{self.path}: changed while `train` checked it (another process writing it?); "
                                 "expected it to hold what it held a moment ago: run the command again")
            try:
                yield self
            except WriteError:  # no room (a full disk, a quota): the same command must work once there is room
                if self.resume_step is None:  # a new run: leave nothing of it (a resumed one keeps its whole last.ckpt)
                    self.remove_run()
                raise
        finally:
            handle.close()

    def remove_run(self) -> None:
        """Remove the run's files (`RUN_FILES`) from the folder, e.g. those a new run wrote before it failed; the
        user's other files and the lock stay."""
        for name in _held(self.path):
            target = self.path / name
            if target.is_dir():
                shutil.rmtree(target, ignore_errors=True)
            else:
                target.unlink(missing_ok=True)


def _busy(path: Path) -> Busy:
    lock = path / LOCK_FILE
    return Busy(f"{path}: held by {atomic.lock_holder(lock)}, another `train` of this run folder (lock {lock}); "
                "expected one process per run folder: wait for it to end, or choose another --out")


def _held(path: Path) -> tuple[str, ...]:
    return tuple(name for name in RUN_FILES if (path / name).exists())


def _stat(path: Path) -> tuple[int, int] | None:
    try:
        st = path.stat()
    except OSError:
        return None
    return st.st_mtime_ns, st.st_size


def prepare_run(cfg: LegoConfig, data_root: str | os.PathLike, run_dir: str | os.PathLike, *, resume: bool,
                overwrite: bool, datamodule: Any = None) -> RunFolder:
    """Checks 1-4 of the module docstring; writes nothing. `datamodule`: None or a `lego.engine.datamodules.LegoDataModule`
    (its root and layout are checked), anything else skips the data checks (a caller's own data)."""
    from pytorch_lightning.utilities import rank_zero_only

    from lego.model.legoformer import check_fits_memory

    cfg.validate()
    check_fits_memory(cfg)
    if cfg.backbone == "vgg16" and cfg.pretrained_backbone:  # the ImageNet weights, fetched now or one line
        from lego.model.backbone import fetch_vgg16_weights

        fetch_vgg16_weights()
    run_dir = Path(run_dir)
    last = run_dir / "checkpoints" / "last.ckpt"
    rank_zero = rank_zero_only.rank == 0
    if resume and overwrite:
        raise UsageError("--resume with --overwrite: expected one of them (continue the run, or replace it)")
    if rank_zero and atomic.is_locked(run_dir / LOCK_FILE):
        raise _busy(run_dir)
    if resume and not last.is_file():
        raise UsageError(f"--resume: {last} not found (expected the run folder of an earlier `train`)")
    # a run's files (rank zero only: under DDP the other ranks start once rank zero has written config.json)
    held = _held(run_dir) if rank_zero else ()
    if not resume and held and not overwrite:
        raise UsageError(f"{run_dir}: already holds a run ({', '.join(held)}); expected --resume to continue it, "
                         "--overwrite to replace it, or a new --out folder")
    last_stat = _stat(last)
    resume_step = check_resume(last, cfg) if resume else None
    if rank_zero:
        from lego.engine.trainer import check_trainer_settings

        check_trainer_settings(cfg)
    source = data_source(datamodule, data_root)
    if source is not None:
        check_dataset(cfg, *source)
    return RunFolder(run_dir, held, resume_step, rank_zero, last_stat)


def check_resume(last: Path, cfg: LegoConfig) -> int:
    """The step of `last`, a training checkpoint that `cfg` may continue: its config is a valid config that its
    weights fit (`lego.engine.checkpoint.load_model`), equal to `cfg` in every field not in `resumable_fields()`."""
    from lego.engine.checkpoint import load_model, read_checkpoint

    raw = read_checkpoint(last)  # a corrupt last.ckpt is one line naming it
    if raw["format"] != "lightning":
        raise DataError(f"{last}: a plain model checkpoint, not a training checkpoint (no optimizer or loop "
                        "state to resume); expected the last.ckpt that `train` writes")
    _, saved = load_model(last)  # DataError unless the config is valid and the weights fit it
    now, then = cfg.to_dict(), saved.to_dict()
    may_change = resumable_fields()
    for key in sorted(set(then) | set(now)):
        if key not in may_change and then.get(key) != now.get(key):
            raise UsageError(f"--resume: config field {key}={now.get(key)!r} differs from {then.get(key)!r} in {last} "
                             f"(the run's checkpoint); expected the run's own config (only "
                             f"{', '.join(sorted(may_change))} may change)")
    return int(raw.get("global_step") or 0)


def data_source(datamodule: Any, data_root: str | os.PathLike) -> tuple[Path, dict[str, Any]] | None:
    """(root, keyword arguments of `list_objects`) of the data a run trains on; None for a caller's own
    datamodule, which is not checked."""
    from lego.engine.datamodules import FeatureDataModule, LegoDataModule

    if datamodule is None:
        return Path(data_root), {}
    if isinstance(datamodule, LegoDataModule) and not isinstance(datamodule, FeatureDataModule):
        kwargs = {"taxonomy_file": datamodule.taxonomy_file, "categories": datamodule.categories,
                  **{k: v for k, v in datamodule.layout.items()
                     if k in ("rendering_template", "voxel_template", "n_renderings")}}
        return Path(datamodule.root), kwargs
    return None


def check_dataset(cfg: LegoConfig, root: Path, list_kwargs: dict[str, Any]) -> None:
    """Check 4 of the module docstring, from the split lists and one voxel file's header."""
    import torch

    from lego.base.config import device_count
    from lego.data import taxonomy as tx
    from lego.data.layout import check_data_root, check_split_lists
    from lego.data.shapenet import check_train_batches, list_objects

    check_data_root(root)
    check_split_lists(root, list_kwargs.get("taxonomy_file"))
    devices = device_count(cfg.devices)
    if devices is None:  # "auto" or "-1": every GPU when training runs on GPUs, else one process
        on_gpu = cfg.accelerator in ("auto", "gpu", "cuda") and torch.cuda.is_available()
        devices = torch.cuda.device_count() if on_gpu else 1
    # an epoch without a batch would "train" 0 steps and save an untrained model
    check_train_batches(root, cfg.batch_size, devices * cfg.num_nodes, **list_kwargs)
    n = int(list_kwargs.get("n_renderings", tx.N_RENDERINGS))
    if cfg.variant == "m":
        if cfg.train_views == 0 and cfg.train_views_high - 1 > n:
            raise UsageError(f"config field train_views_high={cfg.train_views_high}: draws up to "
                             f"{cfg.train_views_high - 1} views per sample, more than the {n} renderings per object "
                             f"of {root}; expected at most {n + 1} (exclusive)")
        for name in ("train_views", "val_views"):
            if getattr(cfg, name) > n:
                raise UsageError(f"config field {name}={getattr(cfg, name)}: more than the {n} renderings per object "
                                 f"of {root}; expected at most {n}")
    check_voxel_grids(cfg, root, list_objects(root, "train", **list_kwargs))


def check_voxel_grids(cfg: LegoConfig, root: Path, objects) -> None:
    """n_vox equals the voxel grid of the train split (from the headers of its voxel files): a config that differs
    from every file is a UsageError (expected n_vox = their side); one odd file among files of side n_vox is a
    DataError naming that file."""
    from lego.data.binvox import read_binvox_header

    want = (cfg.n_vox,) * 3
    first = objects[0]  # check_train_batches: there is one
    dims = read_binvox_header(first.voxel).dims
    if dims == want:
        return  # every file's header is checked against n_vox later (check_data), naming the first odd one
    if len(set(dims)) != 1:
        raise DataError(f"{first.voxel}: holds a {'x'.join(map(str, dims))} grid; expected cubic voxel grids of "
                        f"side n_vox={cfg.n_vox}")
    sides = Counter(read_binvox_header(o.voxel).dims for o in objects)
    if sides[want]:  # the others agree with the config: the first file is the odd one
        raise DataError(f"{first.voxel}: holds a {'x'.join(map(str, dims))} grid, unlike the {sides[want]} other "
                        f"train voxel file(s) of {root} at {cfg.n_vox}^3; expected {'x'.join(map(str, want))} "
                        f"(config field n_vox={cfg.n_vox})")
    common = sides.most_common(1)[0][0]
    raise UsageError(f"config field n_vox={cfg.n_vox}: the voxel files of {root} hold "
                     f"{'x'.join(map(str, common))} grids (e.g. {first.voxel}); expected n_vox={common[0]}")


def check_data(datamodule: Any) -> None:
    """Check 5 of the module docstring, for a `lego.engine.datamodules.LegoDataModule` (a `FeatureDataModule` loads its
    features here); other datamodules are the caller's. Its datasets are built here, once, for training."""
    from lego.engine.datamodules import FeatureDataModule, LegoDataModule

    if not isinstance(datamodule, LegoDataModule):
        return
    datamodule.setup("fit")
    if isinstance(datamodule, FeatureDataModule):
        return
    for split in ("train", "val"):
        dataset = datamodule.dataset(split)
        if dataset._raw is None:  # not decoded into memory: check every file's header
            dataset.check_files()
