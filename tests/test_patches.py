"""The supplementary table at the paper's 4³ patches: an ordinary, opt-in entry of the experiment file
(`decoding_patches` in config/config.yaml), planned, trained and collected like every other ablation."""

from __future__ import annotations

import pytest

from lego.compute import fingerprint
from lego.experiments import ablations, experiment_file, plan
from lego.experiments.measure import per_object_csv
from lego.experiments.plan import Plan, Settings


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
        arm = plan.ablation_config("decoding_patches", "small", scheme)
        assert base.vox_patch == 8 and arm.vox_patch == 4 and arm.n_decoder_queries == 512
        assert arm.to_dict() == {**base.to_dict(), "vox_patch": 4}
        # the stem's pretraining does not read vox_patch: both arms train on the sweep's one stem
        assert fingerprint.stem_key(arm, fake_data) == fingerprint.stem_key(base, fake_data)
        assert fingerprint.model_key(arm, fake_data) != fingerprint.model_key(base, fake_data)


def test_it_runs_only_when_asked_for_by_name(fake_data):
    assert not ablations.get_ablation("decoding_patches").enabled
    everything = Plan.build(Settings.from_config(experiment_file.load(preset="small", data=str(fake_data))))
    assert not any(r.ablation == "decoding_patches" for r in everything.runs)
    asked = Plan.build(Settings.from_config(experiment_file.load(preset="small", data=str(fake_data),
                                                                 only=["decoding_patches"], seeds=2)))
    assert sorted(r.run_id for r in asked.runs) == ["naive-p4-seed0", "naive-p4-seed1", "naive_nar-p4-seed0",
                                                     "naive_nar-p4-seed1"]
    assert {r.config.vox_patch for r in asked.runs} == {4}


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
