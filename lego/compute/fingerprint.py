"""Identities: of a dataset, of the package's code, and of a trained model.

Two trainings are "the same model" when their configs agree on `lego.base.config.model_identity` (the
model, training and hardware fields), on the dataset and on the training code. `model_key` is that
identity as a readable folder name; the sweep's model cache and the tutorials' runs both use it.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any, Sequence

from lego.base.errors import DataError
from lego.base.paths import project_path

# The sources, relative to lego/, whose change changes what they produce. Data generation (synth, shapes, render,
# camera) is not here: its output is the dataset, identified by `data_fingerprint` (lego.data.synth.FORMAT_VERSION).
DATA_READING_CODE = ("data/__init__.py", "data/binvox.py", "data/datamodule.py", "data/layout.py", "data/shapenet.py",
                     "data/taxonomy.py", "data/transforms.py")
TRAINING_CODE = ("model/*.py", *DATA_READING_CODE, "compute/losses.py", "engine/lit.py", "engine/datamodules.py",
                 "engine/train.py", "engine/trainer.py", "engine/stem.py")  # what a trained model depends on
EVAL_CODE = ("engine/evaluate.py", "compute/scoring.py", "compute/metrics.py", *DATA_READING_CODE)  # its test results
BASELINE_CODE = ("jobs/baselines.py", "engine/evaluate.py", "compute/scoring.py", "compute/metrics.py", *DATA_READING_CODE)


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


def code_fingerprint(patterns: Sequence[str] = TRAINING_CODE) -> str:
    """Hash of the package sources matching `patterns` (relative to lego/): after a fix there, the
    cached models or results that depend on them are recomputed."""
    package = Path(__file__).resolve().parents[1]  # lego/
    h = hashlib.sha256()
    for pattern in patterns:
        for path in sorted(package.glob(pattern)):
            h.update(path.relative_to(package).as_posix().encode() + b"\0" + path.read_bytes())
    return h.hexdigest()[:12]


def model_digest(cfg, data_dir: str | os.PathLike, n: int = 12) -> str:
    """The one decision of "the same model": a hash of the config's model identity
    (`lego.base.config.model_identity`), the dataset's fingerprint and the training code's."""
    from lego.base.config import model_identity

    return short_hash({"config": model_identity(cfg), "data": data_fingerprint(data_dir),
                       "code": code_fingerprint()}, n)


def model_key(cfg, data_dir: str | os.PathLike) -> str:
    """Folder name of a trained model: a readable prefix plus `model_digest`."""
    digest = model_digest(cfg, data_dir)
    tv = "tv1-10" if cfg.train_views == 0 else f"tv{cfg.train_views}"
    return f"{cfg.variant}-{cfg.scheme}-q{cfg.n_queries}-{tv}{'-shared' if cfg.share_layers else ''}-seed{cfg.seed}-{digest}"
