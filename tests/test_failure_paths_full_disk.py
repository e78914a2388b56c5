"""A full disk during `train` (issue 34, item 11): after the one line that says to run the command again, the same
command works: a new run leaves nothing behind (its folder is as it was before), a resumed one keeps its whole
last checkpoint. The full disk is simulated by the errno a write raises (ENOSPC) at the first checkpoint."""

from __future__ import annotations

import errno
import os

import pytest
import torch
from cli_helpers import assert_one_line, run

CPU = ["--set", "accelerator=cpu", "--no-progress"]
STEPS = ["--set", "max_steps=4", "--set", "val_every_steps=2"]


def _disk_full_at(monkeypatch, name: str, calls: list[int], at: int = 1) -> None:
    """torch.save of the `at`-th file named `name` (through lego.base.atomic's temporary name) raises ENOSPC."""
    real_save = torch.save

    def save(obj, f, *args, **kwargs):
        if name in str(f):
            calls.append(1)
            if len(calls) == at:
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(f))
        return real_save(obj, f, *args, **kwargs)

    monkeypatch.setattr(torch, "save", save)


@pytest.mark.parametrize("name", ["last", "model"])
def test_a_new_run_that_found_the_disk_full_leaves_nothing(capsys, monkeypatch, data, tmp_path, name):
    run_dir = tmp_path / "run"
    argv = ["train", "--preset", "tiny", *CPU, *STEPS, "--data", data, "--out", run_dir]
    calls: list[int] = []
    with monkeypatch.context() as patch:
        _disk_full_at(patch, f".{name}.", calls)
        code, err, _ = run(capsys, *argv)
    assert calls, "the write never happened"
    assert code == 1
    assert_one_line(err, "cannot be written (no space left", "run the command again")
    left = sorted(p.name for p in run_dir.iterdir()) if run_dir.exists() else []
    assert left in ([], [".lock"]), left  # no config.json, metrics.csv, model.pt or checkpoints/ of a run
    code, err, _ = run(capsys, *argv)  # room again: the same command
    assert code == 0, err
    assert (run_dir / "model.pt").is_file() and torch.load(run_dir / "model.pt", weights_only=True)["finished"]


def test_a_resumed_run_that_found_the_disk_full_resumes_again(capsys, monkeypatch, data, tmp_path):
    run_dir = tmp_path / "run"
    first = ["train", "--preset", "tiny", *CPU, "--set", "max_steps=2", "--set", "val_every_steps=2", "--data", data,
             "--out", run_dir]
    code, err, _ = run(capsys, *first)
    assert code == 0, err
    argv = ["train", "--preset", "tiny", *CPU, *STEPS, "--data", data, "--out", run_dir, "--resume"]
    calls: list[int] = []
    with monkeypatch.context() as patch:
        _disk_full_at(patch, ".last.", calls)
        code, err, _ = run(capsys, *argv)
    assert code == 1
    assert_one_line(err, "cannot be written (no space left", "run the command again")
    assert torch.load(run_dir / "checkpoints" / "last.ckpt", weights_only=True)["global_step"] == 2  # kept whole
    code, err, _ = run(capsys, *argv)
    assert code == 0, err
    assert torch.load(run_dir / "model.pt", weights_only=True)["global_step"] == 4
