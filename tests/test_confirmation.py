"""The confirmation test set: the same generator drawn with another dataset seed, its own dataset and fingerprint,
and a model trained elsewhere evaluated on it with `python -m lego eval` (evaluation only)."""

from __future__ import annotations

import gzip
import io
import json

import pandas as pd
import pytest
import torch

from lego.base.config import resolve
from lego.compute.fingerprint import data_fingerprint
from lego.data import synth, taxonomy
from lego.engine.checkpoint import save_model
from lego.model import build_model
from tests.cli_helpers import assert_one_line, run


def test_the_confirmation_draw_is_as_large_as_the_development_split_and_shares_no_object():
    n = synth.PRESETS["small"]
    development = synth.taxonomy_json(n, synth.DEVELOPMENT_SEED)
    confirmation = synth.taxonomy_json(n, synth.CONFIRMATION_SEED)
    assert synth.CONFIRMATION_SEED != synth.DEVELOPMENT_SEED
    assert [e["taxonomy_id"] for e in confirmation] == [e["taxonomy_id"] for e in development]  # same categories
    n_test = sum(len(e["test"]) for e in confirmation)
    assert n_test == sum(len(e["test"]) for e in development) == 416
    seen = {m for e in development for split in ("train", "val", "test") for m in e[split]}
    assert not seen & {m for e in confirmation for m in e["test"]}


@pytest.fixture(scope="module")
def confirmation(tmp_path_factory):
    return synth.confirmation_excerpt(tmp_path_factory.mktemp("confirm") / "ds", synth.PRESETS["tiny"], workers=2,
                                      progress=False)


def test_the_confirmation_set_is_its_own_dataset(confirmation, tmp_path):
    stamp = json.loads((confirmation / taxonomy.STAMP_FILE).read_text())
    assert stamp["seed"] == synth.CONFIRMATION_SEED and stamp["excerpt"]["split"] == "test"
    entries = json.loads((confirmation / taxonomy.TAXONOMY_FILE).read_text())
    n = synth.PRESETS["tiny"]
    assert all(len(e["test"]) == len(synth.splits(n, synth.CONFIRMATION_SEED, e["taxonomy_id"])["test"])
               for e in entries)  # every test object of the draw
    assert all(e["val"] == [] and len(e["train"]) > 0 for e in entries)  # training voxels only (the prior)
    development = synth.generate_excerpt(tmp_path / "dev", n, synth.DEVELOPMENT_SEED, split="test", per_category=1,
                                         workers=2, progress=False)
    assert data_fingerprint(confirmation) != data_fingerprint(development)
    assert synth.confirmation_excerpt(confirmation, n, progress=False) == confirmation  # made once


def test_eval_scores_a_model_on_the_confirmation_set(confirmation, tmp_path, capsys):
    torch.manual_seed(0)
    cfg = resolve("tiny")
    ckpt = save_model(tmp_path / "model.pt", build_model(cfg).eval(), cfg, preset="tiny", commit="abc")
    out = tmp_path / "confirm.json"
    code, _, printed = run(capsys, "eval", "--ckpt", ckpt, "--data", confirmation, "--views", "1,2", "--out", out,
                           "--per-object", "--device", "cpu")
    assert code == 0 and "per_object" in json.loads(printed.strip().splitlines()[-1])
    results = json.loads(out.read_text())
    assert results["meta"]["data_fingerprint"] == data_fingerprint(confirmation)
    frame = pd.read_csv(io.BytesIO(gzip.decompress(out.with_suffix(".per_object.csv.gz").read_bytes())))
    tests = {m for e in json.loads((confirmation / taxonomy.TAXONOMY_FILE).read_text()) for m in e["test"]}
    assert set(frame["model_id"]) == tests and sorted(set(frame["views"])) == [1, 2]
    assert frame["iou_tau0.3"].tolist() == pytest.approx(frame["iou"].tolist(), abs=1e-6)


def test_confirmation_refuses_its_own_settings_from_the_command_line(tmp_path, capsys):
    code, err, _ = run(capsys, "data", "synth", "--out", tmp_path / "x", "--preset", "tiny", "--confirmation",
                       "--seed", "3")
    assert code == 2
    assert_one_line(err, "--confirmation", "--seed")
    assert not (tmp_path / "x").exists()
