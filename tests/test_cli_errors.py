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


# ------------------------------------------------------------------------------------ issue 42, item 6
def test_an_ablation_named_twice_in_only_is_run_once(data, tmp_path):
    """`--only main_results,main_results` ran and recorded every run of main_results twice."""
    from lego.commands.cli import build_parser
    from lego.commands.job import settings_from_args
    from lego.experiments.ablations import parse_names
    from lego.experiments.plan import Plan

    assert parse_names(["weight_sharing", "main_results", "weight_sharing"]) == ["weight_sharing", "main_results"]
    args = build_parser().parse_args(["sweep", "--preset", "tiny", "--data", str(data), "--results",
                                      str(tmp_path / "r"), "--only", "weight_sharing,weight_sharing"])
    settings = settings_from_args(args)
    assert settings.only == ("weight_sharing",)
    names = [r.name for r in Plan.build(settings).runs]
    assert names and len(names) == len(set(names)), names


def test_a_report_stopped_between_its_metrics_and_its_status_is_redone_for_that_reason(data, tmp_path):
    """A report killed after writing metrics.json but before status.json was redone "because another version of its
    notebook made it"; the reason is the missing status.json."""
    import gzip

    from lego.base import atomic
    from lego.commands.cli import build_parser
    from lego.commands.job import settings_from_args
    from lego.experiments import outputs
    from lego.experiments.graph import notebook_digests
    from lego.experiments.plan import Plan

    args = build_parser().parse_args(["sweep", "--preset", "tiny", "--data", str(data), "--results",
                                      str(tmp_path / "r"), "--only", "weight_sharing"])
    run = Plan.build(settings_from_args(args)).runs[0]
    run.run_dir.mkdir(parents=True)
    atomic.write_json(run.metrics_path, {"ablation": run.ablation, "params_hash": run.params_hash, "overall": {},
                                         "model": {"key": run.model_key}})
    atomic.write_json(run.run_dir / "config.json", {})
    (run.run_dir / "notebook.ipynb").write_text('{"cells": []}')
    (run.run_dir / outputs.PER_OBJECT_FILE).write_bytes(gzip.compress(b"a,b\n1,2\n"))
    why = outputs.report_problem(run, notebook_digests()[run.ablation])  # what the dry run and the workflow say
    assert why == "status.json is missing (its report was stopped before it ended)", why


@pytest.mark.parametrize("command", ["check", "silhouette-check"])
def test_data_check_with_data_option_says_the_root_is_positional(capsys, data, command):
    """`data check --data D` printed the top-level usage and "unrecognized arguments: --data"."""
    code, err, _ = run(capsys, "data", command, "--data", data)
    assert code == 2
    assert_one_line(err, f"--data {data}", "the dataset root is positional", f"python -m lego data {command} {data}`")
    code, err, _ = run(capsys, "data", command)
    assert code == 2
    assert_one_line(err, "the dataset root is missing", f"python -m lego data {command} ROOT")


def test_a_step_count_of_years_is_refused(capsys, data, tmp_path):
    """`max_steps: 1000000000000` was accepted (a planned runtime of 1.5 billion minutes)."""
    import yaml

    from lego.base.config import MAX_STEPS
    from lego.base.paths import project_root
    from lego.experiments.experiment_file import SCHEMA_FILE

    code, err, _ = run(capsys, "sweep", "--preset", "tiny", "--data", data, "--results", tmp_path / "r",
                       "--max-steps", 10**12, "--dry-run")
    assert code == 2
    assert_one_line(err, "--max-steps 1000000000000", f"maximum of {MAX_STEPS}")
    code, err, _ = run(capsys, "train", "--preset", "tiny", "--data", data, "--out", tmp_path / "t",
                       "--set", f"max_steps={10**12}")
    assert code == 2
    assert_one_line(err, "max_steps=1000000000000", f"at most {MAX_STEPS:,} steps")
    assert not (tmp_path / "t").exists()
    schema = yaml.safe_load((project_root() / SCHEMA_FILE).read_text())
    assert schema["properties"]["max_steps"]["maximum"] == MAX_STEPS  # one bound, stated twice: kept equal here
