"""Nothing lost, nothing orphaned (issue 25, items 1, 5 and 6): every check of `train` runs before any file of its
run folder changes (lego.engine.run_folder), the folder is locked for the run's life, and --resume trusts the
checkpoint's own config, not config.json.

A finished two-step run is made once per module; each test copies it, so every test sees the same run.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import torch
from cli_helpers import assert_one_line, run
from PIL import Image

from lego.base import atomic
from lego.base.presets import resolve
from lego.engine.train import fit

CPU = ["--set", "accelerator=cpu", "--no-progress"]
SHORT = ["--set", "max_steps=2", "--set", "val_every_steps=1"]


def tree(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def finished(data, tmp_path_factory) -> Path:
    """A finished `tiny` run of 2 steps (model.pt, metrics.csv, config.json, checkpoints/)."""
    out = tmp_path_factory.mktemp("finished") / "run"
    fit(resolve("tiny", ["accelerator=cpu", "max_steps=2", "val_every_steps=1"]), data, out, preset="tiny",
        progress=False, model_summary=False)
    return out


@pytest.fixture()
def old_run(finished, tmp_path) -> Path:
    out = tmp_path / "old"
    shutil.copytree(finished, out)
    return out


def _train_split_object(root: Path) -> tuple[str, str]:
    entry = json.loads((root / "ShapeNet.json").read_text())[0]
    return entry["taxonomy_id"], entry["train"][-1]


def _broken(data: Path, tmp_path: Path, how: str) -> Path:
    """A copy of the dataset with one file of a train object made unusable in the way `how` names."""
    root = tmp_path / f"data-{how}"
    shutil.copytree(data, root)
    tid, mid = _train_split_object(root)
    png = root / "ShapeNetRendering" / tid / mid / "rendering" / "07.png"
    vox = root / "ShapeNetVox32" / tid / mid / "model.binvox"
    if how == "unreadable-png":
        png.write_bytes(b"not a png")
    elif how == "rgb-png":
        Image.open(png).convert("RGB").save(png)
    elif how == "truncated-png":
        png.write_bytes(png.read_bytes()[:200])
    elif how == "missing-png":
        png.unlink()
    elif how == "truncated-binvox":
        vox.write_bytes(vox.read_bytes()[:100])
    return root


# ---------------------------------------------------------------------------- item 1: checks before any change
@pytest.mark.parametrize("override, field", [("train_views=100", "train_views=100"), ("val_views=100", "val_views=100"),
                                             ("n_vox=64", "n_vox=64"),
                                             ("train_views=0 train_views_high=30", "train_views_high=30")])
def test_overwrite_keeps_the_old_run_when_a_view_or_grid_check_fails(capsys, data, old_run, override, field):
    before = tree(old_run)
    sets = [a for item in override.split() for a in ("--set", item)]
    code, err, _ = run(capsys, "train", "--preset", "tiny", *CPU, *sets, "--data", data, "--out", old_run,
                       "--overwrite")
    assert code == 2
    assert_one_line(err, f"config field {field}", "expected")
    assert tree(old_run) == before  # model.pt, metrics.csv, checkpoints/ and config.json all still there


@pytest.mark.parametrize("how, words", [("unreadable-png", ("07.png", "unreadable PNG")),
                                        ("rgb-png", ("07.png", "image mode RGB", "expected RGBA")),
                                        ("truncated-png", ("07.png", "unreadable PNG")),
                                        ("missing-png", ("07.png", "rendering missing")),
                                        ("truncated-binvox", ("model.binvox", "truncated binvox"))])
def test_overwrite_keeps_the_old_run_when_a_train_file_is_bad(capsys, data, old_run, tmp_path, how, words):
    root = _broken(data, tmp_path, how)
    before = tree(old_run)
    code, err, _ = run(capsys, "train", "--preset", "tiny", *CPU, "--data", root, "--out", old_run, "--overwrite")
    assert code == 1
    assert_one_line(err, *words)
    assert tree(old_run) == before
    # and a new folder: nothing is created, so no config.json is left to block it later
    code, err, _ = run(capsys, "train", "--preset", "tiny", *CPU, "--data", root, "--out", tmp_path / "new")
    assert code == 1 and not (tmp_path / "new").exists()


def test_uncached_splits_are_checked_file_by_file(capsys, monkeypatch, data, old_run, tmp_path):
    """A split too large for the in-memory cache is not decoded up front: each file's header is read instead."""
    from lego.engine import datamodules

    monkeypatch.setattr(datamodules, "DEFAULT_CACHE_LIMIT", 0)
    root = _broken(data, tmp_path, "rgb-png")
    before = tree(old_run)
    code, err, _ = run(capsys, "train", "--preset", "tiny", *CPU, "--data", root, "--out", old_run, "--overwrite")
    assert code == 1
    assert_one_line(err, "07.png", "image mode RGB")
    assert tree(old_run) == before


# ---------------------------------------------------------------------------- item 5: one process per run folder
HOLD = textwrap.dedent("""
    import sys, time
    from lego.base import atomic
    handle = atomic.try_lock(sys.argv[1])
    print("locked" if handle else "busy", flush=True)
    time.sleep(120)
""")


@pytest.mark.parametrize("mode", ["--resume", "--overwrite"])
def test_a_second_train_of_a_locked_folder_is_refused(capsys, data, old_run, mode):
    holder = subprocess.Popen([sys.executable, "-c", HOLD, str(old_run / ".lock")], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        before = tree(old_run)
        code, err, _ = run(capsys, "train", "--preset", "tiny", *CPU, *SHORT, "--data", data, "--out", old_run, mode)
        assert code == 1
        assert_one_line(err, str(old_run), f"held by pid {holder.pid}", "one process per run folder")
        assert tree(old_run) == before
    finally:
        holder.kill()
        holder.wait(timeout=30)
    # the holder has died: the kernel dropped its lock, and the folder can be trained again
    code, err, _ = run(capsys, "train", "--preset", "tiny", *CPU, "--set", "max_steps=3", "--data", data,
                       "--out", old_run, mode)
    assert code == 0, err


def test_the_lock_is_held_while_training_and_released_after(data, tmp_path):
    import pytorch_lightning as pl

    out = tmp_path / "run"
    seen = []

    class Probe(pl.Callback):
        def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
            seen.append(atomic.is_locked(out / ".lock"))  # another open file description: conflicts like a process

    fit(resolve("tiny", ["accelerator=cpu", "max_steps=2"]), data, out, callbacks=[Probe()], preset="tiny",
        progress=False, model_summary=False)
    assert seen == [True, True]
    assert not atomic.is_locked(out / ".lock")


# ---------------------------------------------------------------------------- item 6: the checkpoint is the truth
def test_resume_checks_the_checkpoints_config_not_config_json(capsys, data, old_run):
    (old_run / "config.json").unlink()
    before = tree(old_run)
    code, err, _ = run(capsys, "train", "--preset", "tiny", *CPU, "--set", "lr=0.5", "--data", data, "--out", old_run,
                       "--resume")
    assert code == 2
    assert_one_line(err, "--resume: config field lr=0.5 differs from 0.01", str(old_run / "checkpoints" / "last.ckpt"))
    assert tree(old_run) == before


def test_resume_with_another_architecture_is_refused_and_leaves_the_run_resumable(capsys, data, old_run):
    (old_run / "config.json").unlink()  # only the checkpoint knows the run's config now
    before = tree(old_run)
    code, err, _ = run(capsys, "train", "--preset", "tiny", *CPU, "--set", "n_queries=6", "--data", data,
                       "--out", old_run, "--resume")
    assert code == 2
    assert_one_line(err, "config field n_queries=6 differs from 12")
    assert tree(old_run) == before
    code, err, _ = run(capsys, "train", "--preset", "tiny", *CPU, "--set", "max_steps=3", "--data", data,
                       "--out", old_run, "--resume")
    assert code == 0, err
    assert torch.load(old_run / "model.pt", weights_only=True)["global_step"] == 3


@pytest.mark.parametrize("change, words", [({"n_queries": "12"}, ("n_queries='12'", "expected a value of type int")),
                                           ({"n_queries": 6}, ("do not fit its config", "size mismatch"))])
def test_resume_from_a_checkpoint_whose_config_is_broken(capsys, data, old_run, change, words):
    last = old_run / "checkpoints" / "last.ckpt"
    raw = torch.load(last, weights_only=True)
    raw["hyper_parameters"]["config"].update(change)
    torch.save(raw, last)
    before = tree(old_run)
    code, err, _ = run(capsys, "train", "--preset", "tiny", *CPU, "--data", data, "--out", old_run, "--resume")
    assert code == 1
    assert_one_line(err, str(last), *words)
    assert tree(old_run) == before
