"""A cached stem or model is the same bit for bit whoever makes it: its pretraining, its feature extraction and a
model-cache training run at fixed torch thread counts (lego.compute.versions.STEM_THREADS, TRAIN_THREADS), whatever
the caller's (a tutorial kernel with 1 thread made a stem unlike the workflow's 2-thread one under the same key),
and the caller's count is restored after."""

from __future__ import annotations

import pytest
import torch
from data_fixtures import make_r2n2_dataset

from lego.base.presets import resolve
from lego.compute.versions import STEM_THREADS, TRAIN_THREADS
from lego.engine.trainer import torch_threads


class Stop(Exception):
    pass


@pytest.fixture
def caller_threads():
    before = torch.get_num_threads()
    caller = 3 if STEM_THREADS != 3 else 4  # neither fixed count
    torch.set_num_threads(caller)
    yield caller
    torch.set_num_threads(before)


def test_torch_threads_sets_and_restores(caller_threads):
    with torch_threads(STEM_THREADS):
        assert torch.get_num_threads() == STEM_THREADS
    assert torch.get_num_threads() == caller_threads
    with pytest.raises(Stop), torch_threads(TRAIN_THREADS):
        raise Stop
    assert torch.get_num_threads() == caller_threads


def _record_threads(seen):
    def fake(*args, **kwargs):
        seen.append(torch.get_num_threads())
        raise Stop
    return fake


def test_a_stem_is_pretrained_at_stem_threads_whatever_the_caller(tmp_path, monkeypatch, caller_threads):
    from lego.engine import stem, train

    seen = []
    monkeypatch.setattr(train, "fit", _record_threads(seen))
    make_r2n2_dataset(tmp_path / "data")
    with pytest.raises(Stop):
        stem.ensure_stem(resolve("tiny", ["stem=pretrained"]), tmp_path / "data", tmp_path / "stems")
    assert seen == [STEM_THREADS] and torch.get_num_threads() == caller_threads


def test_a_model_of_the_cache_is_trained_at_train_threads_whatever_the_caller(tmp_path, monkeypatch, caller_threads):
    from lego.engine import stem
    from lego.jobs import model_cache

    seen = []
    monkeypatch.setattr(stem, "fit_with_stem", _record_threads(seen))
    make_r2n2_dataset(tmp_path / "data")
    with pytest.raises(Stop):
        model_cache.train_or_load(resolve("tiny"), tmp_path / "data", tmp_path / "models")
    assert seen == [TRAIN_THREADS] and torch.get_num_threads() == caller_threads
