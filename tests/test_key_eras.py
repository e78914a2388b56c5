"""`describe_key_mismatch` tells which identity made a committed run's model (lego.compute.versions.KEY_ERAS)."""

from __future__ import annotations

import json
from pathlib import Path

from lego.compute import fingerprint
from lego.compute.versions import TRAINING_VERSION

COMMITTED = Path(__file__).resolve().parents[1] / "results" / "query_count" / "q12-seed0" / "metrics.json"


def test_a_committed_run_of_the_source_hash_era_is_named_so():
    metrics = json.loads(COMMITTED.read_text())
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
