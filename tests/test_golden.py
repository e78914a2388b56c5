"""Golden outputs guard the versions that name what the code computes (lego/compute/versions.py).

A short tiny training of every variant and scheme, the stem's pretraining, one evaluation and the baselines
(tests/golden_cases.py) are compared with the numbers committed under tests/golden/. A difference beyond rounding
while the version equals the golden file's means the code computes something else under the same name, so every
cached model (or result) would be silently reused although it is stale: bump the version. A golden file made at
another version is rewritten with `LEGO_UPDATE_GOLDEN=1 pytest tests/test_golden.py` (then commit tests/golden/).
The model and stem keys are golden too: a refactor keeps every key, and a change of what enters a key shows here.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import golden_cases as G
import pytest
from data_fixtures import make_r2n2_dataset

from lego.base.atomic import read_json, write_json
from lego.compute import versions

GOLDEN = Path(__file__).resolve().parent / "golden"
UPDATE = os.environ.get("LEGO_UPDATE_GOLDEN") == "1"
REWRITE = "rewrite the goldens with `LEGO_UPDATE_GOLDEN=1 pytest tests/test_golden.py` and commit tests/golden/"

# Tolerances, relative: a loss to itself, a weight group's sum to its abs-sum, its abs-sum and norm to themselves.
# Measured on this project's 2-core CPU (tests/golden_cases.py, cases as committed), one thread against two (two
# threads sum in another order, as another CPU's kernels do): losses differ by at most 5.5e-7; weight statistics by
# 8.9e-6 in m_naive_full (its single query attends to itself alone, so its query and key weights get a rounding-noise
# gradient) and by 6e-9 elsewhere. A learning rate 1% higher changes the losses by 6.7e-4 (stem) to 6.9e-3 and the
# weights by 2.7e-4 to 1.2e-3 (0.01% higher: losses by 7e-6 to 5.7e-5, which passes). TOLERANCE sits between: 11x
# the largest rounding difference, 2.7x below the smallest response to a 1% lr change.
TOLERANCE = 1e-4
# The model trained on a pretrained stem's features, and those features, carry the rounding noise of the stem's
# pretraining (biases with an exactly-zero gradient, see golden_cases.NOISE_SUFFIXES, in eval-mode BatchNorm): one
# thread against two, 4.4e-3 (m_on_stem) and 4.1e-3 (stem features), as much as a 1% lr change (4.2e-3). These
# numbers catch only a gross change of the feature path (the stem's weights and losses use TOLERANCE).
NOISY_TOLERANCE = 3e-2
NOISY = {"m_on_stem", "stem.features"}
# Evaluation and baselines: metrics in [0, 1], absolute. An untrained model from a fixed seed and the baselines gave
# identical numbers at one and two threads; 1e-3 leaves room for a few voxels at the threshold on another CPU
# (a voxel moves a mean IoU over these 3 objects by about 1e-4 or less: each box holds thousands of voxels).
EVAL_TOLERANCE = 1e-3


@pytest.fixture(scope="module")
def computed(tmp_path_factory) -> dict[str, Any]:
    """Every golden case computed now: {"training": {case: ...}, "stem": ..., "eval": ..., "baselines": ...}."""
    tmp = tmp_path_factory.mktemp("golden")
    data = make_r2n2_dataset(tmp / "data", **G.DATA_OBJECTS)
    training = {case: G.train_case(case, data, tmp / "runs") for case in G.TRAININGS}
    evaluation = G.eval_cases(data)
    return {"training": training, "stem": {"stem": G.stem_case(data, tmp / "runs")},
            "eval": {G.EVAL_CASE: evaluation[G.EVAL_CASE]}, "baselines": {"baselines": evaluation["baselines"]}}


def scaled_differences(golden: dict, now: dict, where: str) -> list[tuple[str, float, float, float]]:
    """(where, golden, now, scaled difference) of every number of one case: stats {"sum", "abs_sum", "norm"}
    relative to their abs-sum or themselves, losses relative to themselves, other numbers absolute."""
    out = []
    if isinstance(golden, dict) and set(golden) == {"sum", "abs_sum", "norm"}:
        for k, scale in (("sum", golden["abs_sum"]), ("abs_sum", golden["abs_sum"]), ("norm", golden["norm"])):
            out.append((f"{where}.{k}", golden[k], now[k], abs(golden[k] - now[k]) / max(abs(scale), 1e-12)))
    elif isinstance(golden, dict):
        for k in sorted(set(golden) | set(now)):
            if k not in golden or k not in now:
                out.append((f"{where}.{k}", golden.get(k), now.get(k), float("inf")))
            else:
                out.extend(scaled_differences(golden[k], now[k], f"{where}.{k}"))
    elif isinstance(golden, list):
        if len(golden) != len(now):
            return [(where, len(golden), len(now), float("inf"))]
        for i, (g, n) in enumerate(zip(golden, now)):
            out.append((f"{where}[{i}]", g, n, abs(g - n) / max(abs(g), 1e-12)))
    elif isinstance(golden, (int, float)) and isinstance(now, (int, float)):
        out.append((where, golden, now, abs(golden - now)))
    elif golden != now:
        out.append((where, golden, now, float("inf")))
    return out


def check(part: str, version_name: str, summary: str, now: dict[str, Any], tolerance: float) -> None:
    """Compare `now` with tests/golden/<part>.json (or rewrite it under LEGO_UPDATE_GOLDEN=1)."""
    path = GOLDEN / f"{part}.json"
    version = getattr(versions, version_name)
    if UPDATE:
        write_json(path, {"version_name": version_name, "version": version, "cases": now})
        return
    golden = read_json(path)
    if golden is None:
        pytest.fail(f"{path}: missing or unreadable; {REWRITE}", pytrace=False)
    if golden.get("version") != version:
        pytest.fail(f"{path}: made at {version_name}={golden.get('version')}, the code has {version_name}={version}; "
                    f"{REWRITE}", pytrace=False)
    keys = [f"{case}: key {golden['cases'][case].get('key')} -> {now[case].get('key')}" for case in now
            if case in golden["cases"] and golden["cases"][case].get("key") != now[case].get("key")]
    diffs = []
    for case in sorted(set(golden["cases"]) | set(now)):
        g = {k: v for k, v in golden["cases"].get(case, {}).items() if k != "key"}
        n = {k: v for k, v in now.get(case, {}).items() if k != "key"}
        for where, gv, nv, d in scaled_differences(g, n, case):
            limit = NOISY_TOLERANCE if case in NOISY or ".".join(where.split(".")[:2]) in NOISY else tolerance
            if d > limit:
                diffs.append(f"  {where}: golden {gv}, now {nv} (difference {d:.2e} > {limit:g})")
    if diffs:
        pytest.fail(f"{summary}\n" + "\n".join(diffs[:12]) + (f"\n  ... {len(diffs) - 12} more" if len(diffs) > 12 else ""),
                    pytrace=False)
    if keys:
        pytest.fail(f"keys changed while {version_name} did not (what enters a key changed: TRAINING_VERSION, which "
                    f"enters the stem key, a config field, its role or read_when, the dataset fingerprint), so every cached result would be remade; if meant, "
                    f"{REWRITE}\n  " + "\n  ".join(keys), pytrace=False)


def test_training_computes_what_its_version_says(computed):
    check("training", "TRAINING_VERSION", "training computes something else: bump TRAINING_VERSION and regenerate",
          computed["training"], TOLERANCE)


def test_stem_pretraining_computes_what_its_version_says(computed):
    check("stem", "STEM_VERSION", "the stem's pretraining computes something else: bump STEM_VERSION and regenerate"
          " (TRAINING_VERSION alone, which enters the stem key too, when the training test fails as well)",
          computed["stem"], TOLERANCE)


def test_evaluation_computes_what_its_version_says(computed):
    check("eval", "EVAL_VERSION", "evaluation computes something else: bump EVAL_VERSION and regenerate",
          computed["eval"], EVAL_TOLERANCE)


def test_baselines_compute_what_their_version_says(computed):
    check("baselines", "BASELINE_VERSION", "the baselines compute something else: bump BASELINE_VERSION and "
          "regenerate", computed["baselines"], EVAL_TOLERANCE)
