"""The trained-model cache shared by the ablation notebooks: train each unique model once, evaluate it once.

Trained models live under MODEL_CACHE (default runs/models/): <model-key>/ is the `lego.engine.train.fit`
run folder (model.pt, checkpoints/last.ckpt, ...), plus cache.json once training finished and
eval-<hash>.json (its test results, shared by the tables that use it). The key
(`lego.compute.fingerprint.model_key`) hashes the config's model identity, the dataset's fingerprint and
TRAINING_VERSION; the evaluation and baseline caches hash EVAL_VERSION (and BASELINE_VERSION) too, so a change of
what they compute is never hidden by a cached result (lego/compute/versions.py says when to bump each). A file lock (<model-key>.lock) makes concurrent runs that need the
same model wait for one training; a training that was interrupted resumes from its last checkpoint.
The trivial baselines are cached there too (baselines-<data>-<versions>-<tau>.json).
"""

from __future__ import annotations

import os
import shutil
import time
from pathlib import Path
from typing import Any, Sequence

from lego.base import atomic
from lego.base.atomic import file_lock, read_json
from lego.base.errors import DataError, UsageError
from lego.base.paths import project_path
from lego.compute.fingerprint import (
    WEIGHTS_CHECKSUM,
    baseline_identity,
    data_fingerprint,
    eval_identity,
    file_sha256,
    model_key,
    short_hash,
)
from lego.compute.versions import TRAIN_THREADS, TRAINING_VERSION


def default_data_dir(preset: str) -> str:
    """data/synthetic-small for the small presets, data/synthetic-tiny for the tiny ones."""
    for size in ("tiny", "small"):
        if preset.startswith(size):
            return f"data/synthetic-{size}"
    raise UsageError(f"--preset {preset}: no default dataset for it; expected --data DIR")




def cached_model_path(cfg, data_dir, cache_dir) -> Path | None:
    """The trained model.pt for (cfg, data) if the cache holds a finished training, else None."""
    folder = project_path(cache_dir) / model_key(cfg, data_dir)
    if (folder / "cache.json").is_file() and (folder / "model.pt").is_file():
        return folder / "model.pt"
    return None


def train_or_load(cfg, data_dir: str | os.PathLike, cache_dir: str | os.PathLike = "runs/models", *,
                  preset: str = "custom", progress: bool = False, stem_cache: str | os.PathLike | None = None):
    """-> (model in eval mode, info). Trains `cfg` on `data_dir` once per cache; later calls load it.

    info: {"key", "path", "reused" (bool), "train_seconds" (of the training that made it), "global_step",
    "training_version" (lego.compute.versions.TRAINING_VERSION of the training that made it)}.
    Concurrent callers with the same key wait on the key's file lock while one trains. A training
    interrupted midway (checkpoints/last.ckpt without cache.json) is resumed.
    """
    from lego.engine.checkpoint import CheckpointError, checkpoint_info, load_model
    from lego.engine.stem import fit_with_stem
    from lego.engine.trainer import torch_threads

    cache = project_path(cache_dir)
    key = model_key(cfg, data_dir)
    folder = cache / key
    reused = True
    with file_lock(cache / f"{key}.lock"):
        record = read_json(folder / "cache.json")
        if record is None or not (folder / "model.pt").is_file():
            reused = False
            resume = (folder / "checkpoints" / "last.ckpt").is_file()
            if folder.exists() and not resume:
                shutil.rmtree(folder)  # a training that died before its first checkpoint
            start = time.perf_counter()
            with torch_threads(TRAIN_THREADS, cfg=cfg):  # the same model whoever trains it (workflow, tutorial)
                fit_with_stem(cfg, project_path(data_dir), folder, resume=resume, preset=preset, progress=progress,
                              stem_cache=None if stem_cache is None else project_path(stem_cache),
                              model_summary=False)
            record = {"key": key, "config": cfg.to_dict(), "data_dir": str(data_dir), "preset": preset,
                      "data_fingerprint": data_fingerprint(data_dir), "training_version": TRAINING_VERSION,
                      "resumed": resume,
                      "train_seconds": round(time.perf_counter() - start, 2),
                      "finished": time.strftime("%Y-%m-%dT%H:%M:%S"),
                      WEIGHTS_CHECKSUM: file_sha256(folder / "model.pt")}  # a damaged model.pt is not done
            atomic.write_json(folder / "cache.json", record)
    try:
        model, _ = load_model(folder / "model.pt", cfg)
        step = checkpoint_info(folder / "model.pt").get("global_step")
    except CheckpointError as err:  # a damaged cached model: say which folder to remove to make it again
        raise DataError(f"{err.path}: {err.why}; remove {folder} to retrain it") from None
    return model, {"key": key, "path": str(folder / "model.pt"), "reused": reused,
                   "train_seconds": record.get("train_seconds"), "global_step": step,
                   "training_version": record.get("training_version")}




def cached_test_features(model, cfg, data_dir: str | os.PathLike, stem_cache: str | os.PathLike | None = None):
    """The cached test-split features of `model`'s pretrained stem (`cached_features`)."""
    return cached_features(model, cfg, data_dir, stem_cache, split="test")


def cached_features(model, cfg, data_dir: str | os.PathLike, stem_cache: str | os.PathLike | None = None, *,
                    split: str):
    """The cached features of `split` of `model`'s pretrained stem (`lego.engine.stem.FeatureDataset`), made once per
    stem and dataset, or None where the model has no pretrained stem or the stem cache (default runs/stems)
    does not hold exactly the stem in `model` (then the images are evaluated). Never trains a stem."""
    if getattr(cfg, "stem", None) != "pretrained":
        return None
    from lego.base.paths import runs_dir
    from lego.engine.stem import ensure_stem, state_hash, stem_key

    cache = Path(stem_cache) if stem_cache is not None else runs_dir() / "stems"
    folder = cache / stem_key(cfg, project_path(data_dir))
    if not (folder / "stem.json").is_file() or not (folder / "stem.pt").is_file():
        return None
    stem = ensure_stem(cfg, project_path(data_dir), cache, splits=(split,))  # the stem is there: at most extracts features
    if state_hash(model.embedding.stem.state_dict()) != stem.stem_hash:
        return None
    return stem.features(split)


def evaluate_model(model, cfg, data_dir: str | os.PathLike, views: Sequence[int], *,
                   cache_dir: str | os.PathLike | None = None, key: str | None = None,
                   stem_cache: str | os.PathLike | None = None) -> dict[str, Any]:
    """The test split (F-score included) at each view count -> `lego.engine.evaluate`'s results dict, with its
    per-object records ("per_object": what `lego.experiments.measure.write_run` keeps for the intervals).

    The val split is evaluated too (IoU only): its mean IoU at each robustness threshold ("val_iou_at",
    `val_iou_at`), from which `lego.experiments.robustness.chosen_threshold` picks the model's own tau without
    looking at the test split.

    A model on a pretrained stem is evaluated on that stem's cached test features (`cached_test_features`,
    `lego.engine.evaluate.evaluate_features`: the same volumes as on the images, without decoding them); any
    other model on the images (`lego.engine.evaluate.evaluate`). With `cache_dir` and the model's cache `key` the
    results are kept next to the model (<key>/eval-<hash>.json), so the runs of several tables that share
    a model evaluate it once.
    """
    from lego.engine.evaluate import evaluate, evaluate_features

    def on(split: str, **kw) -> dict[str, Any]:
        features = cached_features(model, cfg, data_dir, None if stem_cache is None else project_path(stem_cache),
                                   split=split)
        if features is None:
            return evaluate(model, cfg, project_path(data_dir), list(views), split=split, per_object=True, **kw)
        return evaluate_features(model, cfg, features, list(views), data_root=project_path(data_dir), per_object=True,
                                 **kw)

    def run() -> dict[str, Any]:
        from lego.data import list_objects

        results = on("test")
        has_val = bool(list_objects(project_path(data_dir), "val"))  # a dataset without a val split chooses no tau
        results["val_iou_at"] = val_iou_at(on("val", with_fscore=False)["per_object"], views) if has_val else None
        return results

    if cache_dir is None or key is None:
        return run()
    folder = project_path(cache_dir) / key
    spec = {"views": list(views), "threshold": cfg.threshold, "split": "test", "per_object": True,
            "val_iou_at": True, **eval_identity()}
    path = folder / f"eval-{short_hash(spec, 8)}.json"
    with file_lock(project_path(cache_dir) / f"{key}.lock"):
        results = read_json(path)
        if results is None:
            results = run()
            atomic.write_json(path, results)
    return results


def val_iou_at(records: list[dict[str, Any]], views: Sequence[int]) -> dict[str, dict[str, float]]:
    """Per-object records of the val split (with "iou_at") -> {tau: {view count: mean IoU over the objects}}, keys
    as strings (JSON)."""
    taus = sorted({t for r in records for t in (r.get("iou_at") or {})}, key=float)
    return {t: {str(k): sum(r["iou_at"][t][str(k)] for r in records) / len(records) for k in views}
            for t in taus} if records else {}


def baselines_path(data_dir: str | os.PathLike, tau: float, cache_dir: str | os.PathLike = "runs/models") -> Path:
    """Where `baselines` keeps the baselines of a dataset at tau (named by the data's fingerprint and the baselines'
    identity, `lego.compute.fingerprint.baseline_identity`)."""
    return project_path(cache_dir) / f"baselines-{data_fingerprint(data_dir)}-{baseline_identity()}-tau{tau:g}.json"


def baselines_raw(data_dir: str | os.PathLike, tau: float, cache_dir: str | os.PathLike = "runs/models") -> dict:
    """`lego.jobs.baselines.evaluate_baselines` of a dataset's test split at tau, computed once and cached next to
    the models (per-object records included)."""
    from lego.jobs.baselines import evaluate_baselines

    cache = project_path(cache_dir)
    path = baselines_path(data_dir, tau, cache_dir)
    with file_lock(cache / "baselines.lock"):
        raw = read_json(path)
        if raw is None:
            raw = evaluate_baselines(project_path(data_dir), split="test", tau=tau)
            atomic.write_json(path, raw)
    return raw


def baselines(data_dir: str | os.PathLike, tau: float, cache_dir: str | os.PathLike = "runs/models") -> dict:
    """The trivial baselines on the test split, {name: {"threshold", "rule", "iou", "fscore",
    "per_category": {cat: {"iou", "fscore", "n"}}}} at the threshold fit on the training split
    ("best_train") and at tau, computed once per dataset and cached next to the models."""
    raw = baselines_raw(data_dir, tau, cache_dir)
    out = {}
    for name, rules in raw["baselines"].items():
        for rule, r in rules.items():
            overall = r["overall"]["all"]
            out.setdefault(name, {})[rule] = {
                "threshold": r["threshold"], "iou": overall["iou"], "fscore": overall.get("fscore"),
                "iou_category_mean": overall.get("iou_category_mean"),
                "fscore_category_mean": overall.get("fscore_category_mean"),
                "per_category": {c: {"iou": v["iou"], "fscore": v.get("fscore"), "n": v["n"]}
                                 for c, v in r["per_category"]["all"].items()},
            }
    return out


def ensure_data(data_dir: str | os.PathLike) -> Path:
    """The dataset root; data/synthetic-tiny and data/synthetic-small are made when missing (seed 0)."""
    root = project_path(data_dir)
    name = root.name
    if not root.exists() and name.startswith("synthetic-") and name[len("synthetic-"):] in ("tiny", "small"):
        from lego.data.synth import PRESETS, generate

        generate(root, PRESETS[name[len("synthetic-"):]], progress=False)  # under its lock: one process makes it
    data_fingerprint(root)  # a one-line DataError unless it is a dataset
    return root
