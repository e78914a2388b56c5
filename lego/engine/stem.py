"""The pretrained CNN stem (stem="pretrained"): our counterpart of the paper's frozen ImageNet VGG16.

The paper (§3.1, §4.1) freezes an ImageNet VGG16 and trains only what follows it. The CPU presets
have no such stem, so they make one per dataset: a full model with the preset's own settings and
the paper's shared ablation setup (LegoFormer-M, scheme lego, 12 queries, 4 training views, no
sharing, seed 0) is trained `cfg.stem_steps` steps on the *train split only* (validation and test
objects are never seen), and its CNN stem is kept. Every model of a sweep then freezes that stem
and trains its neck, transformer and heads on the stem's features, computed once for all 24 views
of every object (no PNG decoding, no stem forward/backward per step).

`ensure_stem(cfg, data_root, cache_dir)` makes it once per (dataset fingerprint, what the pretraining
reads of the config, TRAINING_VERSION and STEM_VERSION: `stem_key`) and returns a `PretrainedStem`. Under `<cache_dir>/<key>/`:
    run/                     the pretraining's `lego.engine.train.fit` run folder (resumable)
    stem.pt                  {"format", "state_dict" (the stem's weights), "stem_hash", "config"}: weights_only-loadable
    stem.json                the key, the dataset's fingerprint, the pretraining config, the command that makes it
    features-<split>.npy     float32 (objects, 24 views, c, h, w): the stem (eval mode) on the eval-pipeline images
    volumes-<split>.npy      uint8 (objects, 32, 32, 32) occupancy
    features-<split>.json    the stem's hash, the dataset's fingerprint, the object ids, the shape
The features are checked on load against the stem's hash and the dataset's fingerprint and rebuilt
when either differs (never silently reused). Concurrent callers (two sweep workers) wait on a file
lock (`<cache_dir>/<key>.lock`) while one of them trains.

The images are those of the evaluation pipeline (centre crop, fixed background, normalised), which
is also the small presets' `augment=False` training pipeline except for its random background colour.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch

from lego.base.atomic import file_lock
from lego.base.config import LegoConfig
from lego.base.errors import DataError
from lego.base.paths import runs_dir
from lego.compute.fingerprint import (  # noqa: F401
    PRETRAIN_SETUP,
    data_fingerprint,
    pretraining_config,
    short_hash,  # (re-exported: the stem's identity, torch-free)
    stem_key,
)
from lego.compute.versions import STEM_THREADS, STEM_VERSION, TRAINING_VERSION

FORMAT = "lego-stem-1"
FEATURE_SPLITS = ("train", "val")  # training and validation; the sweep adds "test" (lego.jobs.model_cache.evaluate_model)
EXTRACT_CHUNK = 16  # objects per stem forward while extracting features


def state_hash(state: dict[str, torch.Tensor]) -> str:
    """Hash of a state dict's names, shapes and values (what the features depend on)."""
    h = hashlib.sha256()
    for name in sorted(state):
        t = state[name].detach().cpu().contiguous()
        h.update(f"{name}:{t.dtype}:{tuple(t.shape)}".encode())
        h.update(t.numpy().tobytes())
    return h.hexdigest()[:16]


def make_command(cfg: LegoConfig, data_root: str | os.PathLike, preset: str) -> str:
    """The command that makes this stem by hand: `python -m lego stem` with `preset` (or "small" when it
    is not a preset's name) and a --set for every field of the pretraining config that differs from it."""
    from lego.base.config import same_model_fields
    from lego.base.presets import PRESETS, get_preset

    base_name = preset if preset in PRESETS else "small"
    base = pretraining_config(dataclasses.replace(get_preset(base_name), stem="pretrained", stem_steps=cfg.stem_steps))
    pre = pretraining_config(cfg)
    sets = [f" --set {name}={getattr(pre, name)}" for name in same_model_fields()
            if getattr(pre, name) != getattr(base, name)]
    return f"python -m lego stem --preset {base_name} --data {data_root} --set stem_steps={cfg.stem_steps}" + "".join(sets)


# ---------------------------------------------------------------------- the cache's contents
@dataclass
class PretrainedStem:
    """A made stem and its features; see the module docstring for the files."""

    key: str
    folder: Path
    stem_hash: str
    data_fingerprint: str
    reused: bool  # the stem was there already (no pretraining in this call)

    @property
    def stem_path(self) -> Path:
        return self.folder / "stem.pt"

    def state_dict(self) -> dict[str, torch.Tensor]:
        return torch.load(self.stem_path, map_location="cpu", weights_only=True)["state_dict"]

    def record(self) -> dict[str, Any]:
        return json.loads((self.folder / "stem.json").read_text())

    def features(self, split: str) -> "FeatureDataset":
        return FeatureDataset(self.folder, split, stem_hash=self.stem_hash, data_fingerprint=self.data_fingerprint)


def _feature_paths(folder: Path, split: str) -> tuple[Path, Path, Path]:
    return folder / f"features-{split}.npy", folder / f"volumes-{split}.npy", folder / f"features-{split}.json"


def _features_valid(folder: Path, split: str, stem_hash: str, fingerprint: str) -> bool:
    feats, vols, meta_path = _feature_paths(folder, split)
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, ValueError):
        return False
    return (feats.is_file() and vols.is_file() and meta.get("stem_hash") == stem_hash
            and meta.get("data_fingerprint") == fingerprint)


class FeatureDataset:
    """Cached stem features of one split, with `ShapeNetDataset.load_batch`'s contract for features.

    `load_batch(indices, n_views, seed)` -> {"features": float32 (b, v, c, h, w), "volume": float32
    (b, 32, 32, 32), "views": int64 (b, v), "taxonomy_id"/"model_id"/"category": list[str]}. The views
    are drawn exactly as `ShapeNetDataset.load_batch` draws them: for the train split `n_views` distinct
    views per sample from `seeded_generator(seed)` (so the same batch spec picks the same views on
    images and on features); for the other splits the first `n_views` (the fixed order 0, 1, ...).
    The arrays are memory-mapped: sweep workers share one copy in the page cache.
    """

    def __init__(self, folder: str | os.PathLike, split: str, *, stem_hash: str | None = None,
                 data_fingerprint: str | None = None):
        folder = Path(folder)
        feats, vols, meta_path = _feature_paths(folder, split)
        try:
            self.meta = json.loads(meta_path.read_text())
            self.features = np.load(feats, mmap_mode="r")  # (n, V, c, h, w)
            self.volumes = np.load(vols, mmap_mode="r")  # (n, 32, 32, 32)
        except (OSError, ValueError) as err:
            raise DataError(f"{folder}: cannot read the {split} features ({err}); expected files made by lego.engine.stem") from None
        for name, want in (("stem_hash", stem_hash), ("data_fingerprint", data_fingerprint)):
            if want is not None and self.meta.get(name) != want:
                raise DataError(f"{meta_path}: {name} {self.meta.get(name)!r}, expected {want!r} "
                                "(features of another stem or dataset; rebuild with lego.engine.stem.ensure_stem)")
        self.split, self.train = split, split == "train"
        self.objects = self.meta["objects"]  # [[taxonomy_id, model_id, category], ...]
        self.n_renderings = int(self.features.shape[1])

    def __len__(self) -> int:
        return int(self.features.shape[0])

    def select_views(self, n_views: int, generator: torch.Generator) -> list[int]:
        if self.train:
            return torch.randperm(self.n_renderings, generator=generator)[:n_views].tolist()
        return list(range(n_views))

    def load_batch(self, indices: Sequence[int], n_views: int, seed: int | None = None) -> dict:
        from lego.data.shapenet import seeded_generator

        g = seeded_generator(0 if seed is None else seed)
        views = [self.select_views(n_views, g) for _ in indices]
        idx = np.asarray(indices)
        feats = self.features[idx[:, None], np.asarray(views)]  # (b, v, c, h, w), a copy
        objs = [self.objects[i] for i in indices]
        return {"features": torch.from_numpy(np.ascontiguousarray(feats, dtype=np.float32)),
                "volume": torch.from_numpy(self.volumes[idx].astype(np.float32)),
                "views": torch.tensor(views, dtype=torch.long),
                "taxonomy_id": [o[0] for o in objs], "model_id": [o[1] for o in objs],
                "category": [o[2] for o in objs]}


# ---------------------------------------------------------------------- making it
@torch.no_grad()
def extract_features(stem: torch.nn.Module, dataset, out_dir: str | os.PathLike, split: str, *, stem_hash: str,
                     data_fingerprint: str, image_size: int, progress: bool = False) -> Path:
    """Write features-<split>.npy / volumes-<split>.npy / features-<split>.json of `dataset`
    (a ShapeNetDataset, cached or not) under `out_dir`: the stem in eval mode on all its views."""
    from lego.base.atomic import atomic_path
    from lego.base.progress import progress as progress_bar
    from lego.data import transforms as T

    out_dir = Path(out_dir)
    feats_path, vols_path, meta_path = _feature_paths(out_dir, split)
    meta_path.unlink(missing_ok=True)  # invalid until rewritten
    n, v, s = len(dataset), dataset.n_renderings, image_size
    stem = stem.eval()
    probe = stem(torch.zeros(1, 3, s, s))
    shape = (n, v, *probe.shape[1:])
    with atomic_path(feats_path) as tmp_f, atomic_path(vols_path) as tmp_v:
        feats = np.lib.format.open_memmap(tmp_f, mode="w+", dtype=np.float32, shape=shape)
        vols = np.lib.format.open_memmap(tmp_v, mode="w+", dtype=np.uint8, shape=(n, *([dataset.n_vox] * 3)))
        for start in progress_bar(range(0, n, EXTRACT_CHUNK), enabled=progress, desc=f"stem features {split}",
                                  unit="chunk"):
            idx = list(range(start, min(n, start + EXTRACT_CHUNK)))
            raw = torch.stack([dataset.load_raw(i, range(v)) for i in idx])  # (b, V, 4, C, C)
            images = T.eval_pipeline(raw, s).float()  # (b, V, 3, S, S)
            out = stem(images.flatten(0, 1))  # (b V, c, h, w)
            feats[start:start + len(idx)] = out.unflatten(0, (len(idx), v)).numpy()
            vols[start:start + len(idx)] = np.stack([dataset.load_volume(i).numpy() for i in idx]).astype(np.uint8)
        feats.flush()
        vols.flush()
        del feats, vols
    objects = [[o.taxonomy_id, o.model_id, o.category] for o in dataset.objects]
    from lego.base.atomic import write_json

    write_json(meta_path, {"format": FORMAT, "split": split, "stem_hash": stem_hash,
                           "data_fingerprint": data_fingerprint, "shape": list(shape), "objects": objects,
                           "image_pipeline": "eval (centre crop, background 240, normalised)"})
    return feats_path


def _stem_module(cfg: LegoConfig, state: dict[str, torch.Tensor]) -> torch.nn.Module:
    from lego.model.backbone import cnn_stem

    stem, _ = cnn_stem(cfg.cnn_width, cfg.cnn_stages)
    stem.load_state_dict(state)
    return stem.eval()


def ensure_stem(cfg: LegoConfig, data_root: str | os.PathLike, cache_dir: str | os.PathLike | None = None, *,
                preset: str = "custom", splits: Sequence[str] = FEATURE_SPLITS, progress: bool = False
                ) -> PretrainedStem:
    """The pretrained stem of `cfg` on `data_root` and its features of `splits`, made once per cache.

    Trains the pretraining run (`pretraining_config(cfg)`, train split only) unless the cache holds
    its stem; resumes it if it was interrupted; (re)builds the features of `splits` unless they match
    the stem's hash and the dataset's fingerprint. Concurrent callers wait on the key's file lock.
    cache_dir: default runs/stems under the project (LEGO_RUNS_DIR/stems when set).
    """
    from lego.base.atomic import write_json
    from lego.data.layout import check_data_root
    from lego.engine.datamodules import LegoDataModule
    from lego.engine.train import fit
    from lego.engine.trainer import torch_threads

    if cfg.backbone != "cnn":
        raise DataError(f"config field backbone={cfg.backbone!r}: a pretrained stem is made for backbone 'cnn' only")
    check_data_root(data_root)
    cache = Path(cache_dir) if cache_dir is not None else runs_dir() / "stems"
    key = stem_key(cfg, data_root)
    folder = cache / key
    fingerprint = data_fingerprint(data_root)
    pre = pretraining_config(cfg)
    reused = True
    with file_lock(cache / f"{key}.lock"):
        datamodule = None
        record = None
        if (folder / "stem.json").is_file() and (folder / "stem.pt").is_file():
            record = json.loads((folder / "stem.json").read_text())
        if record is None:
            reused = False
            run_dir = folder / "run"
            resume = (run_dir / "checkpoints" / "last.ckpt").is_file()
            if run_dir.exists() and not resume:
                shutil.rmtree(run_dir)  # a pretraining that died before its first checkpoint
            datamodule = LegoDataModule(pre, data_root)  # its decoded images are reused for the features
            start = time.perf_counter()
            with torch_threads(STEM_THREADS, cfg=pre):  # the same stem whoever makes it (workflow, tutorial)
                fit(pre, data_root, run_dir, resume=resume, preset=preset, datamodule=datamodule, progress=progress,
                    model_summary=False)
            seconds = round(time.perf_counter() - start, 2)
            model_state = torch.load(run_dir / "model.pt", map_location="cpu", weights_only=True)["state_dict"]
            state = {k[len("embedding.stem."):]: v for k, v in model_state.items() if k.startswith("embedding.stem.")}
            digest = state_hash(state)
            from lego.base.atomic import torch_save

            torch_save({"format": FORMAT, "state_dict": state, "stem_hash": digest, "config": pre.to_dict()},
                       folder / "stem.pt")
            record = {"format": FORMAT, "key": key, "data_root": str(data_root), "data_fingerprint": fingerprint,
                      "stem_hash": digest, "pretraining_config": pre.to_dict(), "train_split_only": True,
                      "training_version": TRAINING_VERSION, "stem_version": STEM_VERSION,
                      "train_seconds": seconds, "resumed": resume,
                      "command": make_command(cfg, data_root, preset),
                      "finished": time.strftime("%Y-%m-%dT%H:%M:%S")}
            write_json(folder / "stem.json", record)
        state = torch.load(folder / "stem.pt", map_location="cpu", weights_only=True)["state_dict"]
        digest = state_hash(state)  # of the weights as stored now, not as recorded
        if digest != record.get("stem_hash"):
            record = {**record, "stem_hash": digest}
            write_json(folder / "stem.json", record)
        stem = None
        for split in splits:
            if _features_valid(folder, split, digest, fingerprint):
                continue
            if stem is None:
                stem = _stem_module(cfg, state)
            from lego.data.shapenet import ShapeNetDataset

            ds = datamodule._datasets.get(split) if datamodule is not None else None
            if ds is None:
                ds = ShapeNetDataset(data_root, split, image_size=cfg.image_size, train=False, n_vox=cfg.n_vox)
            start = time.perf_counter()
            with torch_threads(STEM_THREADS, cfg=pre):  # features too are the same bit for bit at one thread count
                extract_features(stem, ds, folder, split, stem_hash=digest, data_fingerprint=fingerprint,
                                 image_size=cfg.image_size, progress=progress)
            record = {**record, f"extract_seconds_{split}": round(time.perf_counter() - start, 2)}
            write_json(folder / "stem.json", record)
    return PretrainedStem(key=key, folder=folder, stem_hash=digest, data_fingerprint=fingerprint, reused=reused)


def fit_with_stem(cfg: LegoConfig, data_root: str | os.PathLike, out_dir: str | os.PathLike, resume: bool = False, *,
                  stem_cache: str | os.PathLike | None = None, preset: str = "custom", progress: bool = True,
                  **kwargs) -> Path:
    """`lego.engine.train.fit`, with cfg's pretrained stem made or found first (`ensure_stem`, cached under `stem_cache`,
    default runs/stems) when cfg.stem == "pretrained": what `train`, the model cache and the workflow's model
    jobs call."""
    from lego.engine.train import fit

    stem = ensure_stem(cfg, data_root, stem_cache, preset=preset, progress=progress) if cfg.stem == "pretrained" else None
    return fit(cfg, data_root, out_dir, resume=resume, preset=preset, progress=progress, stem=stem, **kwargs)
