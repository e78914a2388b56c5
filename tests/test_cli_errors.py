"""Bad input to train / eval / predict: one line on stderr naming the thing, exit 1 (data) or 2 (usage)."""

from __future__ import annotations

import pickle

import pytest
from cli_helpers import assert_one_line, run
from data_fixtures import make_r2n2_dataset


def test_checkpoint_of_another_preset(capsys, ckpt, data, tmp_path):
    code, err, _ = run(capsys, "eval", "--ckpt", ckpt, "--preset", "small", "--data", data, "--out", tmp_path / "r.json")
    assert code == 2
    assert_one_line(err, str(ckpt), "preset 'small'", "image_size=32")


@pytest.mark.filterwarnings("ignore:Detected pickle protocol")
def test_missing_and_unsafe_checkpoints(capsys, data, tmp_path):
    code, err, _ = run(capsys, "eval", "--ckpt", tmp_path / "nope.pt", "--data", data, "--out", tmp_path / "r.json")
    assert code == 1
    assert_one_line(err, "nope.pt", "not found")
    evil = tmp_path / "evil.pt"
    evil.write_bytes(pickle.dumps({"config": object()}))  # not loadable with weights_only=True
    code, err, _ = run(capsys, "eval", "--ckpt", evil, "--data", data, "--out", tmp_path / "r.json")
    assert code == 1
    assert_one_line(err, "evil.pt", "not a lego checkpoint")
    assert "weights_only=False" not in err[0]  # never advise loading it unsafely


def test_not_a_dataset(capsys, ckpt, tmp_path):
    (tmp_path / "empty").mkdir()
    code, err, _ = run(capsys, "eval", "--ckpt", ckpt, "--data", tmp_path / "empty", "--out", tmp_path / "r.json")
    assert code == 1
    assert_one_line(err, str(tmp_path / "empty"), "not a dataset")
    code, err, _ = run(capsys, "train", "--preset", "tiny", "--data", tmp_path / "missing", "--out", tmp_path / "run")
    assert code == 1
    assert_one_line(err, "missing", "not a folder")


def test_too_many_views(capsys, ckpt, data, tmp_path):
    code, err, _ = run(capsys, "eval", "--ckpt", ckpt, "--data", data, "--views", "1,25", "--out", tmp_path / "r.json")
    assert code == 2
    assert_one_line(err, "--views 25", "24 views")
    few = make_r2n2_dataset(tmp_path / "few", n_train=1, n_val=1, n_test=1, n_views=6)
    code, err, _ = run(capsys, "eval", "--ckpt", ckpt, "--data", few, "--views", "2,8", "--out", tmp_path / "r.json")
    assert code == 2
    assert_one_line(err, "--views 8", "6 views")
    code, err, _ = run(capsys, "eval", "--ckpt", ckpt, "--data", data, "--views", "1,x", "--out", tmp_path / "r.json")
    assert code == 2
    assert_one_line(err, "--views")


def test_unreadable_image_and_bad_background(capsys, ckpt, tmp_path):
    bad = tmp_path / "photo.png"
    bad.write_text("not an image")
    code, err, _ = run(capsys, "predict", "--ckpt", ckpt, bad, "--out", tmp_path / "p")
    assert code == 1
    assert_one_line(err, "photo.png", "cannot read image")
    code, err, _ = run(capsys, "predict", "--ckpt", ckpt, tmp_path / "absent.jpg", "--out", tmp_path / "p")
    assert code == 1
    assert_one_line(err, "absent.jpg", "not found")
    code, err, _ = run(capsys, "predict", "--ckpt", ckpt, bad, "--background", "1,2", "--out", tmp_path / "p")
    assert code == 2
    assert_one_line(err, "--background")


def test_resume_without_run_and_existing_run(capsys, data, tmp_path):
    code, err, _ = run(capsys, "train", "--preset", "tiny", "--data", data, "--out", tmp_path / "run", "--resume")
    assert code == 2
    assert_one_line(err, "--resume", "last.ckpt")
    (tmp_path / "old" / "checkpoints").mkdir(parents=True)
    (tmp_path / "old" / "checkpoints" / "last.ckpt").write_bytes(b"x")
    code, err, _ = run(capsys, "train", "--preset", "tiny", "--data", data, "--out", tmp_path / "old")
    assert code == 2
    assert_one_line(err, "already holds a run")


def test_eval_needs_ckpt_or_baseline(capsys, data, tmp_path):
    code, err, _ = run(capsys, "eval", "--data", data, "--out", tmp_path / "r.json")
    assert code == 2
    assert_one_line(err, "--ckpt")
    code, err, _ = run(capsys, "eval", "--baseline", "--data", data, "--out", tmp_path / "b.json", "--no-fscore")
    assert code == 0 and (tmp_path / "b.md").is_file()
