"""Failure paths a careful user hits (issue 14): one line naming the thing, exit 2 (usage) / 1 (data) / 130
(interrupted), nothing lost or half-written, and every check made before any work.

The signal tests start real `python -m lego train` processes and send real SIGINTs, each bounded by
timeouts; every process a test starts is ended in a `finally`. Read-only folders are made with
mechanisms that hold for root too (a path under a regular file; /sys, which root cannot write either).
"""

from __future__ import annotations

import json
import os
import shlex
import signal
import subprocess
import sys
import tempfile
import time
import typing
from pathlib import Path

import numpy as np
import pytest
import torch
from cli_helpers import assert_one_line, run, sigint_as_default
from data_fixtures import make_r2n2_dataset
from PIL import Image

from lego.base.presets import resolve
from lego.commands.cli import main
from lego.engine.checkpoint import save_model
from lego.model import build_model

CPU = ["--set", "accelerator=cpu", "--no-progress"]


def tree(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


# ---------------------------------------------------------------------------- config fields
@pytest.mark.parametrize("override, field", [
    ("lr=nan", "lr"), ("lr=inf", "lr"), ("weight_decay=-1", "weight_decay"), ("precision=garbage", "precision"),
    ("devices=abc", "devices"), ("devices=0", "devices"), ("devices=0,0", "devices"), ("num_workers=-3", "num_workers"),
    ("max_steps=-5", "max_steps"), ("max_steps=0", "max_steps"), ("max_epochs=0", "max_epochs"),
    ("strategy=garbage", "strategy"), ("accelerator=garbage", "accelerator"), ("seed=-1", "seed"),
    ("seed=4294967296", "seed"), ("val_every_steps=0", "val_every_steps"), ("log_every_steps=-1", "log_every_steps"),
    ("num_nodes=0", "num_nodes"), ("factor_bias_init=nan", "factor_bias_init"),
])
def test_bad_config_field_is_one_line_at_info(capsys, override, field):
    code, err, _ = run(capsys, "info", "--preset", "tiny", "--set", override)
    assert code == 2
    assert_one_line(err, f"config field {field}=", "expected")


def test_no_step_or_epoch_limit_is_refused(capsys):
    resolve("tiny", ["max_steps=-1", "max_epochs=2"])  # one limit is enough
    code, err, _ = run(capsys, "info", "--preset", "tiny", "--set", "max_steps=-1", "--set", "max_epochs=-1")
    assert code == 2
    assert_one_line(err, "max_steps", "never stops")


@pytest.mark.parametrize("override", ["precision=bf16-mixed", "precision=16", "precision=64-true", "devices=2",
                                      "devices=0,1", "devices=3,", "devices=-1", "strategy=ddp", "accelerator=gpu",
                                      "max_epochs=3", "seed=4294967295", "num_workers=0"])
def test_lightning_values_pass(override):
    resolve("tiny", [override])


def test_accepted_values_are_lightnings():
    """The lists in lego.base.config are Lightning's own (so a Lightning upgrade that changes them fails here)."""
    from lightning_fabric.connector import (
        _PRECISION_INPUT_STR,
        _PRECISION_INPUT_STR_ALIAS,
    )
    from pytorch_lightning.accelerators import AcceleratorRegistry
    from pytorch_lightning.strategies import StrategyRegistry

    from lego.base.config import ACCELERATORS, PRECISIONS, STRATEGIES

    assert set(PRECISIONS) == set(typing.get_args(_PRECISION_INPUT_STR)) | set(typing.get_args(_PRECISION_INPUT_STR_ALIAS))
    assert set(STRATEGIES) == {"auto", *StrategyRegistry.available_strategies()}
    assert set(ACCELERATORS) == {"auto", "gpu", *AcceleratorRegistry.available_accelerators()}


def test_train_with_nan_lr_is_one_line_and_writes_nothing(capsys, data, tmp_path):
    code, err, _ = run(capsys, "train", "--preset", "tiny", *CPU, "--set", "lr=nan", "--data", data,
                       "--out", tmp_path / "run")
    assert code == 2
    assert_one_line(err, "config field lr=nan")
    assert not (tmp_path / "run").exists()


# ---------------------------------------------------------------------------- run folders
@pytest.mark.parametrize("held", ["model.pt", "config.json", "metrics.csv", "checkpoints/step2.ckpt"])
def test_folder_holding_a_run_is_refused(capsys, data, tmp_path, held):
    run_dir = tmp_path / "old"
    (run_dir / held).parent.mkdir(parents=True, exist_ok=True)
    (run_dir / held).write_text("an earlier run")
    before = tree(run_dir)
    code, err, _ = run(capsys, "train", "--preset", "tiny", *CPU, "--data", data, "--out", run_dir)
    assert code == 2
    assert_one_line(err, str(run_dir), "already holds a run", held.split("/")[0], "--resume", "--overwrite")
    assert tree(run_dir) == before


def test_overwrite_replaces_the_old_run(capsys, data, tmp_path):
    run_dir = tmp_path / "old"
    (run_dir / "checkpoints").mkdir(parents=True)
    (run_dir / "metrics.csv").write_text("step,epoch,train_loss\n500,9,0.01\n")
    (run_dir / "config.json").write_text("{}")
    (run_dir / "checkpoints" / "step500.ckpt").write_text("old")
    (run_dir / "notes.txt").write_text("the user's own file")
    # bad data: every check comes first, so the old run is still whole
    empty = make_r2n2_dataset(tmp_path / "empty", n_train=0, n_val=1, n_test=0)
    code, err, _ = run(capsys, "train", "--preset", "tiny", *CPU, "--data", empty, "--out", run_dir, "--overwrite")
    assert code == 1 and (run_dir / "checkpoints" / "step500.ckpt").is_file()
    code, err, out = run(capsys, "train", "--preset", "tiny", *CPU, "--set", "max_steps=2", "--set", "log_every_steps=1",
                         "--data", data, "--out", run_dir, "--overwrite")
    assert code == 0, err
    steps = [line.split(",")[0] for line in (run_dir / "metrics.csv").read_text().splitlines()[1:]]
    assert steps == ["0", "1"]  # nothing appended to the old rows
    assert not (run_dir / "checkpoints" / "step500.ckpt").exists()
    assert json.loads((run_dir / "config.json").read_text())["config"]["max_steps"] == 2
    assert (run_dir / "notes.txt").read_text() == "the user's own file"
    with pytest.raises(SystemExit) as exit_:  # argparse: not allowed together
        main(["train", "--preset", "tiny", "--data", str(data), "--out", str(run_dir), "--overwrite", "--resume"])
    assert exit_.value.code == 2


def test_resume_with_corrupt_last_ckpt(capsys, data, tmp_path):
    last = tmp_path / "run" / "checkpoints" / "last.ckpt"
    last.parent.mkdir(parents=True)
    last.write_bytes(os.urandom(3000))
    code, err, _ = run(capsys, "train", "--preset", "tiny", *CPU, "--data", data, "--out", tmp_path / "run", "--resume")
    assert code == 1
    assert_one_line(err, str(last), "not a lego checkpoint")
    assert "weights_only=False" not in err[0]
    cfg = resolve("tiny")
    save_model(last, build_model(cfg), cfg, preset="tiny")  # a model.pt copied to last.ckpt
    code, err, _ = run(capsys, "train", "--preset", "tiny", *CPU, "--data", data, "--out", tmp_path / "run", "--resume")
    assert code == 1
    assert_one_line(err, str(last), "not a training checkpoint")


def test_random_bytes_checkpoint_is_not_a_lego_checkpoint(capsys, data, tmp_path, ckpt):
    junk = tmp_path / "junk.pt"
    junk.write_bytes(np.random.default_rng(0).bytes(4096))
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(Path(ckpt).read_bytes()[:2000])
    for path, what in ((junk, "not a lego checkpoint"), (truncated, "truncated or corrupt")):
        code, err, _ = run(capsys, "eval", "--ckpt", path, "--data", data, "--out", tmp_path / "r.json")
        assert code == 1
        assert_one_line(err, str(path), what)
        assert "weights_only" not in err[0]


# ---------------------------------------------------------------------------- empty splits and epochs
def test_empty_taxonomy_and_empty_train_split(capsys, data, tmp_path):
    import shutil

    for name, taxonomy in (("none", []), ("no-train", None)):
        root = tmp_path / name
        shutil.copytree(data, root)
        if taxonomy is None:
            taxonomy = json.loads((root / "ShapeNet.json").read_text())
            for entry in taxonomy:
                entry["train"] = []
        (root / "ShapeNet.json").write_text(json.dumps(taxonomy))
        code, _, out = run(capsys, "data", "check", root)
        assert code == 1 and str(root / "ShapeNet.json") in out and "OK" not in out
        code, err, _ = run(capsys, "train", "--preset", "tiny", *CPU, "--data", root, "--out", tmp_path / f"run-{name}")
        assert code == 1
        assert_one_line(err, str(root / "ShapeNet.json"), "train split lists no objects")
        assert not (tmp_path / f"run-{name}").exists()


def test_epoch_without_a_batch_under_ddp(capsys, data, tmp_path):
    """3 train objects, batch 8 on 2 processes, last short batch dropped: no batch for either rank."""
    code, err, _ = run(capsys, "train", "--preset", "tiny", *CPU, "--set", "devices=2", "--set", "strategy=ddp",
                       "--data", data, "--out", tmp_path / "run")
    assert code == 1
    assert_one_line(err, "3 object(s)", "batch_size=8 on 2 processes", "at least 16")
    assert not (tmp_path / "run").exists()


def test_summary_line_printed_by_rank_zero_only(capsys, monkeypatch, data, tmp_path):
    """Under DDP every rank runs the command; only rank zero prints the final JSON line."""
    from pytorch_lightning.utilities import rank_zero_only

    import lego.engine.train

    monkeypatch.setattr(lego.engine.train, "fit", lambda cfg, data_root, out, **kw: Path(out) / "model.pt")
    printed = []
    for rank in (0, 1):
        monkeypatch.setattr(rank_zero_only, "rank", rank)
        code, _, out = run(capsys, "train", "--preset", "tiny", *CPU, "--data", data, "--out", tmp_path / "r")
        assert code == 0
        printed.append(out.strip())
    assert json.loads(printed[0])["run_dir"] == str(tmp_path / "r") and printed[1] == ""


# ---------------------------------------------------------------------------- images
def _jpeg_as_png(root: Path) -> Path:
    """Every object's view 00 becomes a JPEG (RGB, no alpha) that keeps its .png name; returns one of them."""
    paths = sorted(root.glob("ShapeNetRendering/*/*/rendering/00.png"))
    for p in paths:
        Image.open(p).convert("RGB").save(p, format="JPEG")
    return paths[0]


def test_jpeg_named_png_is_refused_everywhere(capsys, data, tmp_path, ckpt):
    """One rule for data check, train and eval: renderings are RGBA (alpha marks the background)."""
    import shutil

    from lego.base.errors import DataError
    from lego.data.layout import read_rendering

    root = tmp_path / "jpeg"
    shutil.copytree(data, root)
    one = _jpeg_as_png(root)
    code, _, out = run(capsys, "data", "check", root)
    assert code == 1 and f"{one}: image mode RGB (a JPEG file named .png), expected RGBA" in out
    with pytest.raises(DataError, match="mode RGB .a JPEG file named .png., expected RGBA"):
        read_rendering(one)
    code, err, _ = run(capsys, "train", "--preset", "tiny", *CPU, "--set", "max_steps=1", "--data", root,
                       "--out", tmp_path / "run")
    assert code == 1
    assert_one_line(err, "image mode RGB", "expected RGBA")
    code, err, _ = run(capsys, "eval", "--ckpt", ckpt, "--data", root, "--views", "1", "--no-fscore",
                       "--device", "cpu", "--out", tmp_path / "r.json")
    assert code == 1
    assert "image mode RGB" in err[-1] and "expected RGBA" in err[-1] and "Traceback" not in "".join(err)
    assert not (tmp_path / "r.json").exists()


def test_predict_16_bit_grey_png_uses_its_range(capsys, tmp_path, ckpt):
    from lego.commands.predict import read_image

    ramp = (np.arange(64 * 64, dtype=np.uint32) * 16).astype(np.uint16).reshape(64, 64)  # 0..65520
    Image.fromarray(ramp).save(tmp_path / "grey16.png")
    assert Image.open(tmp_path / "grey16.png").mode == "I;16"
    rgba = read_image(tmp_path / "grey16.png")
    assert rgba.shape == (4, 64, 64)
    assert abs(rgba[0].float().mean().item() - 127.5) < 1  # scaled from 0..65535, not clipped at 255
    assert (rgba[0] == 255).float().mean().item() < 0.01 and torch.equal(rgba[0], rgba[2])
    code, err, out = run(capsys, "predict", "--ckpt", ckpt, tmp_path / "grey16.png", "--out", tmp_path / "p")
    assert code == 0, err


def test_predict_decompression_bomb(capsys, tmp_path, ckpt):
    import struct
    import zlib

    def chunk(kind: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))

    def header_only_png(name: str, side: int) -> Path:  # a side x side RGB header with almost no data
        path = tmp_path / name
        path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", side, side, 8, 2, 0, 0, 0))
                         + chunk(b"IDAT", zlib.compress(b"\0" * 100)) + chunk(b"IEND", b""))
        return path

    # a decompression bomb, and one under PIL's own limit but over ours: both refused before decoding
    for path, words in ((header_only_png("bomb.png", 30000), ("too large", "8192x8192")),
                        (header_only_png("big.png", 9000), ("9000x9000", "8192x8192"))):
        code, err, _ = run(capsys, "predict", "--ckpt", ckpt, path, "--out", tmp_path / "p")
        assert code == 1
        assert_one_line(err, str(path), *words)


def test_predict_out_is_an_existing_file(capsys, tmp_path, ckpt):
    image = tmp_path / "view.png"
    Image.fromarray(np.full((40, 40, 3), 100, np.uint8)).save(image)
    target = tmp_path / "result.txt"
    target.write_text("keep me")
    code, err, _ = run(capsys, "predict", "--ckpt", ckpt, image, "--out", target)
    assert code == 2
    assert_one_line(err, f"--out {target}", "is a file", "expected a folder")
    assert target.read_text() == "keep me"


# ---------------------------------------------------------------------------- devices and --out
@pytest.mark.skipif(torch.cuda.is_available(), reason="needs a machine without a CUDA GPU")
def test_cuda_device_without_a_gpu(capsys, data, tmp_path, ckpt):
    image = tmp_path / "view.png"
    Image.fromarray(np.full((40, 40, 3), 100, np.uint8)).save(image)
    for argv in (["eval", "--ckpt", ckpt, "--data", data, "--out", tmp_path / "r.json"],
                 ["predict", "--ckpt", ckpt, image, "--out", tmp_path / "p"]):
        code, err, _ = run(capsys, *argv, "--device", "cuda")
        assert code == 2
        assert_one_line(err, "--device cuda", "no CUDA GPU", "expected --device cpu")
    code, err, _ = run(capsys, "predict", "--ckpt", ckpt, image, "--out", tmp_path / "p", "--device", "potato")
    assert code == 2
    assert_one_line(err, "--device 'potato'")
    assert not (tmp_path / "r.json").exists() and not (tmp_path / "p").exists()


def _unwritable_folder(tmp_path: Path) -> Path:
    """A folder nothing can be written in, root included: /sys (sysfs refuses new files), else a chmod'ed one."""
    try:
        with tempfile.TemporaryFile(dir="/sys"):
            pass
    except OSError:
        return Path("/sys")
    if os.geteuid() == 0:
        pytest.skip("no folder this root process cannot write to (/sys is writable here)")
    folder = tmp_path / "read-only"
    folder.mkdir()
    folder.chmod(0o555)
    return folder


@pytest.mark.parametrize("how", ["under-a-file", "read-only"])
def test_unwritable_out_is_refused_before_any_work(capsys, data, tmp_path, how):
    """Each command names --out before it reads anything: the (missing) checkpoint and data are never reached."""
    if how == "under-a-file":
        (tmp_path / "a-file").write_text("x")
        base = tmp_path / "a-file"
    else:
        base = _unwritable_folder(tmp_path)
    missing = tmp_path / "missing"
    commands = {
        "train": ["train", "--preset", "tiny", *CPU, "--data", missing, "--out", base / "run"],
        "eval": ["eval", "--ckpt", missing / "model.pt", "--data", missing, "--out", base / "r.json"],
        "predict": ["predict", "--ckpt", missing / "model.pt", missing / "x.png", "--out", base / "p"],
        "synth": ["data", "synth", "--out", base / "dataset", "--objects-per-category", "1"],
    }
    for name, argv in commands.items():
        code, err, _ = run(capsys, *argv)
        assert code == 2, (name, err)
        assert_one_line(err, "--out", str(base))  # not the missing checkpoint, data or image


def test_eval_out_suffix_checked_first(capsys, tmp_path):
    code, err, _ = run(capsys, "eval", "--ckpt", tmp_path / "missing.pt", "--data", tmp_path, "--out", tmp_path / "r.txt")
    assert code == 2
    assert_one_line(err, "--out", "r.txt", ".json")


# ---------------------------------------------------------------------------- Ctrl-C during train
def _start_train(data: Path, out: Path, *extra: str) -> subprocess.Popen:
    argv = [sys.executable, "-m", "lego", "train", "--preset", "tiny", "--set", "accelerator=cpu", "--no-progress",
            "--data", str(data), "--out", str(out), *extra]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            preexec_fn=sigint_as_default)


def _wait_for(path: Path, proc: subprocess.Popen, timeout: float = 120) -> None:
    deadline = time.monotonic() + timeout
    while not path.exists():
        if proc.poll() is not None:
            pytest.fail(f"train ended (rc {proc.returncode}) before {path} appeared: {proc.stderr.read()[-2000:]}")
        if time.monotonic() > deadline:
            pytest.fail(f"{path} did not appear within {timeout} s")
        time.sleep(0.2)


def _interrupt(proc: subprocess.Popen) -> tuple[int, list[str]]:
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    return proc.returncode, [line for line in err.splitlines() if line.strip()]


def _end(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.kill()
    proc.communicate(timeout=30)


def test_sigint_names_the_checkpoint_and_the_resume_command(data, tmp_path):
    out = tmp_path / "run"
    proc = _start_train(data, out, "--set", "max_steps=100000", "--set", "val_every_steps=2")
    try:
        _wait_for(out / "checkpoints" / "last.ckpt", proc)
        time.sleep(0.5)
        code, err = _interrupt(proc)
    finally:
        _end(proc)
    assert code == 130, err
    last = err[-1]
    assert last.startswith("python -m lego train: error: interrupted by SIGINT at step "), err
    assert f"the last checkpoint is {out / 'checkpoints' / 'last.ckpt'} (step " in last
    assert "Traceback" not in "\n".join(err)
    command = shlex.split(last.split("resume with: ", 1)[1])
    assert command[:4] == ["python", "-m", "lego", "train"] and command[-1] == "--resume"
    step = int(last.split("(step ", 1)[1].split(")")[0])
    # the printed command resumes (with a step limit just past the checkpoint, to keep the test short)
    resumed = subprocess.run([sys.executable, *command[1:-1], "--set", f"max_steps={step + 1}", "--resume"],
                             capture_output=True, text=True, timeout=180, env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert torch.load(out / "model.pt", weights_only=True)["global_step"] == step + 1


def test_trainer_settings_this_machine_cannot_run(capsys, data, tmp_path):
    """Valid Lightning values this machine lacks (a GPU, DeepSpeed): one line before any file is written."""
    cases = [["--set", "strategy=deepspeed"]]
    if not torch.cuda.is_available():
        cases.append(["--set", "accelerator=gpu"])
    try:
        import deepspeed  # noqa: F401

        cases.pop(0)
    except ImportError:
        pass
    if not cases:
        pytest.skip("this machine has a GPU and DeepSpeed")
    for extra in cases:
        argv = ["train", "--preset", "tiny", "--no-progress", *extra, "--data", data, "--out", tmp_path / "run"]
        if "accelerator=gpu" not in extra:
            argv += ["--set", "accelerator=cpu"]
        code, err, _ = run(capsys, *argv)
        assert code == 2
        assert_one_line(err, "not usable on this machine", extra[1].split("=")[1])
        assert not (tmp_path / "run").exists()
