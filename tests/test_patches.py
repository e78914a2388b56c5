"""The supplementary table at the paper's 4³ patches (`lego.experiments.patches`, `python -m lego patches`)."""

from __future__ import annotations

import numpy as np
import pytest

from lego.compute import fingerprint
from lego.experiments import patches, plan
from lego.experiments.measure import per_object_csv, read_per_object

from cli_helpers import assert_one_line, run


@pytest.fixture()
def fake_data(tmp_path):
    """Just enough of a dataset for model keys: the taxonomy file."""
    root = tmp_path / "data"
    root.mkdir()
    (root / "ShapeNet.json").write_text('[{"taxonomy_id": "03001627", "train": ["a"], "test": ["b"]}]')
    return root


def test_the_patch_arms_change_the_patch_side_only(fake_data):
    for scheme in ("naive", "naive_nar"):
        base = plan.ablation_config("decoding_schemes", "small", scheme)
        arm = patches.arm_config("small", scheme, patches.PAPER_PATCH, 0)
        assert base.vox_patch == 8 and arm.vox_patch == 4 and arm.n_decoder_queries == 512
        assert arm.to_dict() == {**base.to_dict(), "vox_patch": 4}
    for scheme in ("naive_full", "lego"):  # the decoding-schemes ablation's own models: the same keys, trained once
        cfg = patches.arm_config("small", scheme, None, 0)
        assert fingerprint.model_key(cfg, fake_data) == fingerprint.model_key(
            plan.ablation_config("decoding_schemes", "small", scheme), fake_data)
    assert patches.arm_name(patches.arm_config("small", "naive", 4, 2)) == "naive-p4-seed2"
    assert patches.arm_name(patches.arm_config("small", "lego", None, 0)) == "lego-seed0"


def _frame(tmp_path, name, ious):
    records = [{"taxonomy_id": "03001627", "model_id": f"m{i}", "category": "chair", "iou": {"4": v},
                "fscore": {"4": v / 2}, "block_coverage": None} for i, v in enumerate(ious)]
    path = tmp_path / f"{name}.csv.gz"
    path.write_bytes(per_object_csv(records))
    return read_per_object(path)


def test_comparisons_pair_the_arms_by_object(tmp_path):
    rng = np.random.default_rng(0)
    base = rng.uniform(0.3, 0.7, 40)
    arms = [{"name": "naive-p4-seed0", "scheme": "naive", "vox_patch": 4},
            {"name": "naive-p8-seed0", "scheme": "naive", "vox_patch": 8},
            {"name": "lego-seed0", "scheme": "lego", "vox_patch": 8}]
    frames = {"naive-p4-seed0": _frame(tmp_path, "a", base - 0.05), "naive-p8-seed0": _frame(tmp_path, "b", base),
              "lego-seed0": _frame(tmp_path, "c", base + 0.02)}
    out = {(c["a"], c["b"], c["metric"]): c for c in patches.comparisons(arms, frames) if c["views"] == 4}
    side = out[("naive-p4-seed0", "naive-p8-seed0", "iou")]  # 4³ against 8³: -0.05 on every object
    assert side["mean"] == pytest.approx(-0.05) and side["low"] == pytest.approx(-0.05) and side["n_objects"] == 40
    assert out[("lego-seed0", "naive-p4-seed0", "iou")]["mean"] == pytest.approx(0.07)
    assert ("lego-seed0", "naive-p8-seed0", "fscore") in out


def test_step_cost_measures_a_training_step():
    cost = patches.step_cost(plan.ablation_config("decoding_schemes", "tiny", "lego"), steps=1)
    assert cost["step_ms"] > 0 and cost["peak_memory_mb"] >= 0 and cost["threads"] == 1
    assert "first training step" in cost["memory_method"]


@pytest.mark.parametrize("args, expected", [
    (["--preset", "nope"], "--preset 'nope': expected one of"),
    (["--seed", "-1"], "--seed -1: expected 0 or more"),
    (["--max-steps", "0"], "--max-steps 0: expected -1"),
    (["--eval-views", "0"], "--views"),
])
def test_bad_arguments_get_one_line(capsys, args, expected):
    code, err, _ = run(capsys, "patches", *args)
    assert code == 2
    assert_one_line(err, expected)


def test_per_object_rows_are_the_same_bytes_from_a_fresh_evaluation_and_from_the_json_cache():
    """A fresh evaluation lists an object's view counts in ascending order; the JSON evaluation cache (sorted keys)
    gives them back as sorted strings ("1", "12", "2"). Both must write the same file, rows in ascending views."""
    import gzip
    import json

    views = [1, 2, 3, 12, 20]
    fresh = [{"taxonomy_id": "03001627", "model_id": f"m{i}", "category": "chair",
              "iou": {str(k): k / 100 + i for k in views}, "fscore": {str(k): k / 200 for k in views},
              "block_coverage": None} for i in range(2)]
    cached = json.loads(json.dumps(fresh, sort_keys=True))
    assert list(cached[0]["iou"]) == ["1", "12", "2", "20", "3"]
    assert per_object_csv(cached) == per_object_csv(fresh)
    rows = gzip.decompress(per_object_csv(cached)).decode().splitlines()[1:]
    assert [int(r.split(",")[3]) for r in rows] == views * 2


def test_stems_and_models_are_made_at_the_workflows_thread_counts(monkeypatch, fake_data, tmp_path):
    """`lego patches` pretrains a stem at STEM_THREADS and trains at TRAIN_THREADS, what the workflow's jobs use,
    so its models are the ones the sweep makes (training is deterministic at a given thread count only)."""
    import torch

    from lego.engine import stem as stem_module
    from lego.jobs import model_cache

    class Stop(Exception):
        pass

    seen = {}

    def fake_train(cfg, *args, **kwargs):
        seen["train"] = torch.get_num_threads()
        raise Stop

    monkeypatch.setattr(stem_module, "ensure_stem", lambda cfg, *a, **k: seen.setdefault("stem", torch.get_num_threads()))
    monkeypatch.setattr(model_cache, "train_or_load", fake_train)
    monkeypatch.setattr(model_cache, "ensure_data", lambda data_dir: None)
    before = torch.get_num_threads()
    torch.set_num_threads(3)  # neither count: what is seen must come from the command
    try:
        with pytest.raises(Stop):
            patches.run("small", str(fake_data), str(tmp_path / "results"), str(tmp_path / "models"))
        assert torch.get_num_threads() == 3
    finally:
        torch.set_num_threads(before)
    assert seen == {"stem": plan.STEM_THREADS, "train": plan.TRAIN_THREADS}
