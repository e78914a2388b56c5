"""Every config field declares its role once; the lists that decide what a checkpoint, a resume and a
cached model must agree on are derived from those roles (lego.base.config)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from PIL import Image

from lego.base import config as C
from lego.base.errors import UsageError
from lego.base.presets import resolve
from lego.commands.cli import main
from lego.engine.checkpoint import load_model, save_model
from lego.model import build_model

# A value other than the tiny preset's for every field that is not a model field (str fields need one
# here; bool, int and float fields fall back to a flip or a small change). A new str field fails
# `test_every_field_has_a_role_and_an_override_here` until it is added.
OTHER_VALUES = {
    "optimizer": "adamw", "lr_schedule": "cosine", "query_init": "uniform", "accelerator": "cpu", "devices": "1",
    "strategy": "auto", "precision": "bf16-mixed", "train_views_low": 2, "train_views_high": 7, "train_views": 0,
    "max_steps": 30, "warmup_steps": 5, "max_epochs": 3, "threshold": 0.5, "dropout": 0.2, "factor_bias_init": -1.0,
    "weight_decay": 0.01, "num_nodes": 1, "stem": "pretrained", "eval_pipeline": "public",
}


def other_value(cfg: C.LegoConfig, name: str):
    if name in OTHER_VALUES:
        return OTHER_VALUES[name]
    value = getattr(cfg, name)
    if isinstance(value, bool):
        return not value
    if isinstance(value, int):
        return value + 1
    if isinstance(value, float):
        return value * 0.5 if value else 0.1
    raise AssertionError(f"config field {name}: add a value to OTHER_VALUES")


def non_model_fields() -> list[str]:
    return [f.name for f in dataclasses.fields(C.LegoConfig) if f.metadata["role"] != C.MODEL]


def test_every_field_has_a_role_and_an_override_here():
    tiny = resolve("tiny")
    for f in dataclasses.fields(C.LegoConfig):
        assert f.metadata.get("role") in C.ROLES, f"config field {f.name} declares no role (use _f(default, ROLE))"
    for name in non_model_fields():
        other_value(tiny, name)  # raises for a field this test cannot vary yet


def test_derived_lists():
    assert set(C.model_fields()) >= {"d_model", "n_queries", "scheme", "variant", "share_layers", "image_size"}
    assert not set(C.model_fields()) & {"lr", "optimizer", "lr_schedule", "factor_bias_init", "weight_decay",
                                        "threshold", "devices", "seed"}
    assert "threshold" not in C.same_model_fields() and "log_every_steps" not in C.same_model_fields()
    assert {"lr", "seed", "n_queries", "precision"} <= set(C.same_model_fields())
    assert {"max_steps", "devices", "num_workers", "val_every_steps"} <= set(C.resumable_fields())
    assert "lr" not in C.resumable_fields()
    a, b = resolve("tiny"), resolve("tiny", {"threshold": 0.4, "log_every_steps": 1})
    assert C.model_identity(a) == C.model_identity(b) != C.model_identity(resolve("tiny", {"lr": 0.5}))


def _checkpoint(tmp_path, overrides: dict) -> tuple:
    cfg = resolve("tiny", overrides)
    torch.manual_seed(0)
    return save_model(tmp_path / "model.pt", build_model(cfg).eval(), cfg, preset="tiny", commit="x"), cfg


@pytest.mark.parametrize("name", non_model_fields())
def test_a_training_only_override_is_accepted_with_and_without_it(name, tmp_path):
    value = other_value(resolve("tiny"), name)
    path, cfg = _checkpoint(tmp_path, {name: value})
    _, loaded = load_model(path, "tiny", overrides=[f"{name}={value}"])
    assert getattr(loaded, name) == getattr(cfg, name)
    load_model(path, "tiny")  # the preset without the override: still the same architecture
    load_model(path)


@pytest.mark.parametrize("override", ["lr_schedule=cosine", "optimizer=adagrad"])
def test_eval_and_predict_accept_their_own_preset(override, data, tmp_path):
    path, _ = _checkpoint(tmp_path, dict([override.split("=")]))
    for extra in ([], ["--set", override]):
        assert main(["eval", "--ckpt", str(path), "--data", str(data), "--preset", "tiny", *extra, "--views", "1",
                     "--no-fscore", "--out", str(tmp_path / "e.json")]) == 0
        Image.fromarray(np.full((40, 40, 4), 200, np.uint8), "RGBA").save(tmp_path / "v.png")
        assert main(["predict", "--ckpt", str(path), str(tmp_path / "v.png"), "--preset", "tiny", *extra,
                     "--out", str(tmp_path / f"pred{len(extra)}")]) == 0


def test_an_architecture_difference_is_refused_naming_the_field(tmp_path, capsys):
    path, _ = _checkpoint(tmp_path, {"n_queries": 6})
    with pytest.raises(UsageError, match=r"n_queries=6.*expects n_queries=12"):
        load_model(path, "tiny")
    load_model(path, "tiny", overrides=["n_queries=6"])
    Image.fromarray(np.full((40, 40, 4), 200, np.uint8), "RGBA").save(tmp_path / "v.png")
    assert main(["predict", "--ckpt", str(path), str(tmp_path / "v.png"), "--preset", "tiny",
                 "--out", str(tmp_path / "p")]) == 2
    assert "n_queries" in capsys.readouterr().err
