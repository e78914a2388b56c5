"""`describe_key_mismatch` tells which identity made a committed run's model (lego.compute.versions.KEY_ERAS)."""

from __future__ import annotations

from lego.compute import fingerprint
from lego.compute.versions import TRAINING_VERSION

# What a run of the source-hash era recorded (results/query_count/q12-seed2/metrics.json, made at a825a79): its model
# has no training_version. Written out here, so that regenerating that run does not take the test's case away.
SOURCE_HASH_ERA = {"ablation": "query_count", "run_id": "q12-seed2-8497be65",
                   "model": {"global_step": 7500, "key": "m-lego-q12-tv4-seed2-1f656276ef6c", "reused": True},
                   "env": {"git_commit": "a825a79f8497ddbea1e04b8d93377657a1466eba", "threads": 1}}


def test_a_committed_run_of_the_source_hash_era_is_named_so():
    metrics = SOURCE_HASH_ERA
    line = fingerprint.describe_key_mismatch(metrics)
    assert line is not None and "\n" not in line
    assert metrics["model"]["key"] in line and "source files" in line
    assert metrics["env"]["git_commit"][:7] in line and f"TRAINING_VERSION={TRAINING_VERSION}" in line


def test_a_model_of_this_version_matches_and_one_of_another_does_not():
    metrics = {"ablation": "query_count", "run_id": "q12-seed0-x", "model": {"key": "m-lego-k", "training_version":
                                                                              TRAINING_VERSION}}
    assert fingerprint.describe_key_mismatch(metrics) is None
    older = {**metrics, "model": {"key": "m-lego-k", "training_version": TRAINING_VERSION - 1}}
    line = fingerprint.describe_key_mismatch(older)
    assert f"TRAINING_VERSION={TRAINING_VERSION - 1}" in line and "query_count/q12-seed0-x" in line
    assert fingerprint.describe_key_mismatch({}) is not None  # nothing recorded: not this version
