"""What the code computes, named by hand: the versions that enter every cached result's identity.

A cached model, stem, evaluation or baseline is reused while its identity is unchanged. The identity holds the
config fields that matter (`lego.base.config.model_identity`), the dataset's fingerprint and one of these versions:
an edit that does not change what is computed (a comment, a docstring, a renamed local, a moved function) keeps
every key; an edit that does change it must bump the version, and the golden tests (tests/test_golden.py, the
committed outputs under tests/golden/) fail until it is bumped: "training computes something else: bump
TRAINING_VERSION and regenerate". After a bump, rewrite the goldens with
`LEGO_UPDATE_GOLDEN=1 pytest tests/test_golden.py` and commit them with the bump.

Before these versions existed (up to commit 45980ff), keys hashed the bytes of ~20 source files instead
(`KEY_ERAS`); `lego.compute.fingerprint.describe_key_mismatch` tells a run of that era from one of today's.
"""

from __future__ import annotations

# Bump when a training computes other weights from the same config and data: the model (lego/model/), the loss
# (lego/compute/losses.py), the optimiser, schedule, EMA and loop (lego/engine/lit.py, train.py, trainer.py), how
# training batches are read and drawn (lego/data/ readers and transforms, lego/engine/datamodules.py, the stem's
# cached features in lego/engine/stem.py), or the initialisation. Enters every model key.
TRAINING_VERSION = 1

# Bump when an evaluation of the same model gives other numbers or other per-object records: the metrics
# (lego/compute/metrics.py, scoring.py), the evaluation loop and its view choice (lego/engine/evaluate.py), how test
# images or volumes are read (lego/data/). Enters the evaluation cache's key (runs/models/<key>/eval-<hash>.json)
# and the baselines' identity. 2: the per-object records gained IoU at each robustness threshold and the F-score
# ceiling, and the val split is scored too (the values of version 1 are unchanged; its caches lack the new fields).
EVAL_VERSION = 2

# Bump when the stem's pretraining computes another stem or other features from the same config and data: its
# pretraining setup and feature extraction (lego/engine/stem.py). A change of training itself bumps
# TRAINING_VERSION, which enters the stem key too (the pretraining is a training).
STEM_VERSION = 1

# Bump when the trivial baselines (lego/jobs/baselines.py: the mean training grid, the per-category mean, their
# thresholds) give other numbers; their identity is this and EVAL_VERSION (they are scored by the same metrics).
BASELINE_VERSION = 1

# Torch threads of a CPU stem pretraining and of a CPU training of the model cache. They enter no key, but float sums
# run in another order with another thread count, so a cached stem or model is the same bit for bit only when every
# maker (the workflow's jobs, a tutorial, `lego stem`) uses these: `lego.engine.trainer.torch_threads` around each.
STEM_THREADS = 2
TRAIN_THREADS = 1  # a small model is fastest on one core; a sweep runs one training per core

# The identities keys have had, newest first: what `describe_key_mismatch` names.
KEY_ERAS = {
    "versions": "explicit versions (lego/compute/versions.py)",
    "source-hash": "a hash of the bytes of the training code's source files (lego/compute/fingerprint.py up to "
                   "commit 45980ff)",
}
