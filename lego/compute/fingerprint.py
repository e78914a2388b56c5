"""Identities: of a dataset, of a trained model, of an evaluation and of the baselines.

Two trainings are "the same model" when their configs agree on `lego.base.config.model_identity` (the
model, training and hardware fields the code reads), on the dataset and on `lego.compute.versions.TRAINING_VERSION`
(what training computes, named by hand and guarded by tests/test_golden.py). `model_key` is that identity as a
readable folder name; the sweep's model cache and the tutorials' runs both use it. `describe_key_mismatch` says,
for a committed run, which identity made its model and which this code has.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from typing import Any

from lego.base.config import ABLATION_BASE, LegoConfig, model_identity, read_fields
from lego.base.errors import DataError
from lego.base.paths import project_path
from lego.compute.versions import BASELINE_VERSION, EVAL_VERSION, KEY_ERAS, STEM_VERSION, TRAINING_VERSION


def canonical_json(data: Any) -> str:
    return json.dumps(data, sort_keys=True, separators=(",", ":"), default=str)


def short_hash(data: Any, n: int = 10) -> str:
    """The first `n` hex digits of the SHA-256 of `data` as canonical JSON."""
    return hashlib.sha256(canonical_json(data).encode()).hexdigest()[:n]


def data_fingerprint(data_dir: str | os.PathLike) -> str:
    """Hash of the dataset's taxonomy file (its splits) and synth stamp: the same data, the same hash."""
    from lego.data.taxonomy import STAMP_FILE, TAXONOMY_FILE

    root = project_path(data_dir)
    tax = root / TAXONOMY_FILE
    if not tax.is_file():
        size = "tiny" if "tiny" in root.name else "small"
        raise DataError(f"{root}: not a dataset, {TAXONOMY_FILE} is missing (expected a dataset in the 3D-R2N2 "
                        f"layout, e.g. `python -m lego data synth --out {data_dir} --preset {size}`)")
    h = hashlib.sha256(tax.read_bytes())
    stamp = root / STAMP_FILE
    if stamp.is_file():
        h.update(stamp.read_bytes())
    return h.hexdigest()[:12]


def model_digest(cfg, data_dir: str | os.PathLike, n: int = 12) -> str:
    """The one decision of "the same model": a hash of the config's model identity
    (`lego.base.config.model_identity`), the dataset's fingerprint and TRAINING_VERSION."""
    return short_hash({"config": model_identity(cfg), "data": data_fingerprint(data_dir),
                       "training_version": TRAINING_VERSION}, n)


def model_key(cfg, data_dir: str | os.PathLike) -> str:
    """Folder name of a trained model: a readable prefix plus `model_digest`. The prefix names only what the
    config's code reads (the naive schemes read no query count: `m-naive_nar-tv4-seed0-...`), so one training is one
    key; the digest alone is its identity (`same_model`)."""
    digest = model_digest(cfg, data_dir)
    tv = "tv1-10" if cfg.train_views == 0 else f"tv{cfg.train_views}"
    queries = f"-q{cfg.n_queries}" if "n_queries" in read_fields(cfg) else ""
    return f"{cfg.variant}-{cfg.scheme}{queries}-{tv}{'-shared' if cfg.share_layers else ''}-seed{cfg.seed}-{digest}"


def key_digest(key: object) -> str | None:
    """The digest a model key ends with (its identity), or None for something that is no model key."""
    tail = str(key).rsplit("-", 1)[-1] if key else ""
    return tail if len(tail) == 12 and all(c in "0123456789abcdef" for c in tail) else None


def same_model(a: object, b: object) -> bool:
    """Whether two model keys name the same training: the same digest (`model_digest`). Their readable prefixes may
    differ: one recorded before the prefix named only what a config reads (`m-naive_nar-q12-tv4-...` then)."""
    return a == b or (key_digest(a) is not None and key_digest(a) == key_digest(b))


WEIGHTS_CHECKSUM = "model_sha256"  # a model cache's cache.json: the SHA-256 of its model.pt as its training wrote it


def file_sha256(path: str | os.PathLike) -> str:
    """The SHA-256 of a file's bytes (hex), read in 4 MiB pieces."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(1 << 22):
            h.update(chunk)
    return h.hexdigest()


def eval_identity() -> dict[str, int]:
    """What an evaluation's cached results depend on beyond the model and the request: EVAL_VERSION."""
    return {"eval_version": EVAL_VERSION}


def baseline_identity() -> str:
    """The trivial baselines' code identity (beside the dataset's fingerprint): their own version and the metrics'."""
    return short_hash({"eval_version": EVAL_VERSION, "baseline_version": BASELINE_VERSION}, 8)


def describe_key_mismatch(metrics: dict[str, Any]) -> str | None:
    """For a finished run's metrics.json: None when its model was trained at this code's TRAINING_VERSION, else one
    line saying which identity made the model (a TRAINING_VERSION, or the source-hash keys before versions existed)
    and which this code has, so that `lego sweep` would train it again. The dataset's fingerprint is not compared
    here (`lego.experiments.plan.current_model_key` recomputes the whole key where the dataset is on this machine)."""
    model = metrics.get("model") if isinstance(metrics.get("model"), dict) else {}
    made = model.get("training_version")
    if made == TRAINING_VERSION:
        return None
    run = f"{metrics.get('ablation', '?')}/{metrics.get('run_id', '?')}"
    if made is None:
        commit = str((metrics.get("env") or {}).get("git_commit") or "unknown")[:7]
        era = f"{KEY_ERAS['source-hash']}, at commit {commit}"
    else:
        era = f"TRAINING_VERSION={made}"
    return (f"{run}: its model {model.get('key', '?')} was keyed by {era}; this code keys models by "
            f"TRAINING_VERSION={TRAINING_VERSION} (lego/compute/versions.py), so `lego sweep` would train it again")


# ------------------------------------------------------------------------------------ the pretrained stem
# The paper's shared ablation setup (lego.base.config.ABLATION_BASE): the one model whose stem every run shares.
PRETRAIN_SETUP = {**ABLATION_BASE, "val_views": 4, "seed": 0}


def pretraining_config(cfg: LegoConfig) -> LegoConfig:
    """The config of the run that pretrains `cfg`'s stem: cfg's own settings, the shared ablation setup,
    stem="trained" and max_steps=cfg.stem_steps."""
    return dataclasses.replace(cfg, **PRETRAIN_SETUP, stem="trained", max_steps=cfg.stem_steps,
                               max_epochs=-1).validate()


def stem_key(cfg: LegoConfig, data_root: str | os.PathLike) -> str:
    """Cache key: a readable prefix + a hash of what the pretraining reads (the identity of its config,
    `model_identity(pretraining_config(cfg))`: the same-model fields that config's code reads, so no field of the
    patch schemes, of -S or of a drawn view count), the data, TRAINING_VERSION and STEM_VERSION."""
    digest = short_hash({"config": model_identity(pretraining_config(cfg)), "data": data_fingerprint(data_root),
                         "training_version": TRAINING_VERSION, "stem_version": STEM_VERSION}, 12)
    return f"stem-cnn{cfg.cnn_width}x{cfg.cnn_stages}-{cfg.image_size}px-{cfg.stem_steps}steps-{digest}"
