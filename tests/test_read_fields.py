"""A config field that declares `read_when` (lego.base.config) is left out of a model's and a stem's identity where
its predicate is false, so two configs that differ only there share a key. That is safe only if no code reads the
field there: a short training with the field changed must give bit-for-bit the same weights."""

from __future__ import annotations

import dataclasses

import pytest
import torch
from data_fixtures import make_r2n2_dataset

from lego.base.config import LegoConfig, model_identity, read_fields
from lego.base.presets import resolve
from lego.engine.train import fit

BASE = {"max_steps": 2, "batch_size": 4, "val_every_steps": 1000, "log_every_steps": 1, "num_workers": 0,
        "warmup_steps": 1}
# (preset, overrides of the base config, the unread fields changed to another valid value)
CASES = {
    "m_lego_cnn": ("tiny", {}, {
        "pretrained_backbone": True, "freeze_backbone": False, "stem_steps": 7, "s_channels": 4, "s_patch": 4,
        "s_patch_projection": False, "s_token_layout": "public", "vox_patch": 8, "weight_decay": 0.5,
        "train_views_low": 2, "train_views_high": 5}),
    "s_lego": ("tiny-s", {}, {"m_channels": 3}),
    "m_naive_nar": ("tiny", {"scheme": "naive_nar", "vox_patch": 8}, {"n_queries": 5, "factor_bias_init": -2.0}),
    "m_vgg16": ("tiny", {"backbone": "vgg16", "image_size": 64, "batch_size": 2, "train_views": 2, "val_views": 2}, {"cnn_width": 4, "cnn_stages": 1}),
}


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return make_r2n2_dataset(tmp_path_factory.mktemp("data"), n_train=1, n_val=1, n_test=1)


def trained_state(cfg: LegoConfig, data, folder) -> dict[str, torch.Tensor]:
    path = fit(cfg, data, folder, preset="custom", progress=False, model_summary=False)
    return torch.load(path, map_location="cpu", weights_only=True)["state_dict"]


def test_the_read_when_fields_are_all_exercised():
    declared = {f.name for f in dataclasses.fields(LegoConfig) if f.metadata.get("read_when") is not None}
    changed = {name for _, _, unread in CASES.values() for name in unread}
    assert declared == changed, f"add a case for {sorted(declared - changed)}; not declared: {sorted(changed - declared)}"


@pytest.mark.parametrize("case", sorted(CASES))
def test_an_unread_field_changes_neither_the_identity_nor_the_weights(case, data, tmp_path):
    preset, overrides, unread = CASES[case]
    cfg = resolve(preset, {**BASE, **overrides})
    other = dataclasses.replace(cfg, **unread).validate()
    assert not set(unread) & set(read_fields(cfg)), f"{case}: these fields are read here: {sorted(unread)}"
    assert model_identity(other) == model_identity(cfg)
    if cfg.backbone == "vgg16":  # pretrained_backbone is read for vgg16 only; the case does not download weights
        assert not cfg.pretrained_backbone
    a, b = trained_state(cfg, data, tmp_path / "a"), trained_state(other, data, tmp_path / "b")
    assert a.keys() == b.keys()
    differing = [name for name in a if not torch.equal(a[name], b[name])]
    assert not differing, f"{case}: the unread fields {sorted(unread)} changed {differing[:5]}"
