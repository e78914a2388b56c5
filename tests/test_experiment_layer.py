"""The experiment layer's own behaviour: the experiment file's validation (one line naming the key), the default
results folder of a preset and dataset, which Snakemake command lines run no job (`informational_run`: only a real
run moves incomplete outputs aside), and, end to end on a tiny sweep, a path with a space and a `$(...)` in it
reaching the jobs quoted, a truncated metrics.json listed by a dry run and remade by a real run, and every run scored
on the confirmation test set, a damaged scoring remade alone."""

from __future__ import annotations

import json
import os
import shlex
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from data_fixtures import make_r2n2_dataset

from lego.base.errors import UsageError
from lego.commands.cli import main
from lego.experiments import experiment_file
from lego.experiments.graph import informational_run
from lego.experiments.plan import Settings, default_results

ROOT = Path(__file__).resolve().parents[1]


# ------------------------------------------------------------------------------------ the experiment file
def _sweep_error(tmp_path, capsys, text: str) -> str:
    """`lego sweep --dry-run --experiment FILE` with FILE = text: exit 2 and one line; -> that line."""
    path = tmp_path / "experiment.yaml"
    path.write_text(textwrap.dedent(text))
    capsys.readouterr()
    assert main(["sweep", "--experiment", str(path), "--dry-run"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert str(path) in err[0], err  # the file it is in
    return err[0]


def test_seeds_0_in_the_experiment_file_is_one_line_naming_the_key(tmp_path, capsys):
    line = _sweep_error(tmp_path, capsys, "seeds: 0\n")
    assert "seeds: 0 is less than the minimum of 1" in line and "expected seeds 0..N-1" in line, line


def test_an_unknown_key_is_one_line_naming_it(tmp_path, capsys):
    line = _sweep_error(tmp_path, capsys, "seedz: 3\n")
    assert "'seedz'" in line and "not allowed" in line, line


def test_an_ablation_entry_without_param_is_one_line_naming_the_entry(tmp_path, capsys):
    line = _sweep_error(tmp_path, capsys, """
        ablations:
          decoder_depth:
            title: Decoder depth
            notebook: notebooks/ablations/ablation.ipynb
            field: n_dec_layers
            values: [1, 2]
    """)
    assert "ablations.decoder_depth" in line and "'param' is a required property" in line, line


def test_a_bad_option_names_the_option_not_the_file(capsys):
    with pytest.raises(UsageError, match=r"^--seeds 0: 0 is less than the minimum of 1"):
        experiment_file.load(seeds=0)
    with pytest.raises(UsageError, match=r"^--max-steps 0: 0 is not allowed \(expected bound every training"):
        experiment_file.load(max_steps=0)


def test_the_committed_experiment_file_is_valid_and_fills_defaults():
    config = experiment_file.load()
    assert config["seeds"] >= 1 and "query_count" in config["ablations"]
    assert config["ablations"]["query_count"]["enabled"] is True  # a schema default written in


# ------------------------------------------------------------------------------------ the default results folder
@pytest.mark.parametrize("preset,data,expected", [
    ("small", "data/synthetic-small", "results"),
    ("small", "data/synthetic-small/", "results"),
    ("tiny", "data/synthetic-tiny", "results/tiny-synthetic-tiny"),
    ("small", "data/synthetic-tiny", "results/small-synthetic-tiny"),
    ("paper-m", "data/ShapeNet", "results/paper-m-ShapeNet"),
])
def test_default_results(preset, data, expected):
    assert default_results(preset, data) == expected
    assert Settings(preset, data, results="").results == expected  # "" in the experiment file means this
    assert Settings(preset, data, results="elsewhere").results == "elsewhere"  # a folder given is kept


def test_a_tiny_sweep_never_writes_into_the_committed_results():
    assert Settings.from_config(experiment_file.load(preset="tiny", data="data/synthetic-tiny")).results \
        == "results/tiny-synthetic-tiny"


# ------------------------------------------------------------------------------------ the confirmation test set
@pytest.mark.parametrize("data,confirmation,expected", [
    ("data/synthetic-small", "auto", "data/synthetic-small-confirm"),  # made by `data synth --confirmation`
    ("data/synthetic-tiny/", "auto", "data/synthetic-tiny-confirm"),
    ("data/ShapeNet", "auto", None),  # a user's dataset has no confirmation set unless one is named
    ("data/ShapeNet", "data/ShapeNet-test2", "data/ShapeNet-test2"),
    ("data/synthetic-small", "", None),
    ("data/synthetic-small-draw2", "auto", "data/synthetic-small-confirm"),  # every draw is scored on the same set
])
def test_the_confirmation_set_of_a_dataset(data, confirmation, expected):
    assert Settings("small", data, confirmation=confirmation).confirmation_data == expected


@pytest.mark.parametrize("data,size,seed", [
    ("data/synthetic-small", "small", 0), ("data/synthetic-small-draw2", "small", 2), ("x/synthetic-tiny-draw7", "tiny", 7),
    ("data/synthetic-huge", None, 0), ("data/ShapeNet", None, 0), ("data/synthetic-small-confirm", None, 0),
])
def test_a_second_draw_of_the_synthetic_data_is_named_by_its_seed(data, size, seed):
    from lego.experiments.plan import synthetic_seed, synthetic_size

    assert (synthetic_size(data), synthetic_seed(data)) == (size, seed)


def test_the_confirmation_seed_cannot_be_a_training_draw():
    with pytest.raises(UsageError, match="draws the confirmation test set"):
        Settings("small", "data/synthetic-small-draw1")


def test_the_committed_experiment_scores_every_run_on_the_confirmation_set_the_workflow_makes():
    from lego.experiments.graph import Graph

    g = Graph(experiment_file.load(None))
    assert g.confirmation_data == "data/synthetic-small-confirm" and g.confirmation_size == "small"
    assert g.confirmation_marker_path.startswith("data/synthetic-small-confirm/")
    assert Graph(experiment_file.load(None, confirmation="")).confirmation_data is None


# ------------------------------------------------------------------------------------ informational_run
@pytest.mark.parametrize("argv", [
    ["--dry-run"], ["-n"], ["-np"], ["--cores", "2", "-n"], ["--summary"], ["--dag"], ["--rulegraph"], ["--lint"],
    ["--list-changes", "code"], ["--dry-run=True"], ["--unlock"], ["--version"], ["-h"],
])
def test_informational_run_is_a_command_line_that_runs_no_job(argv):
    assert informational_run(argv)


@pytest.mark.parametrize("argv", [
    [], ["--cores", "2"], ["-c2"], ["-j", "2"], ["--forceall"], ["-F"], ["results/tables.md"],
    ["--cores", "2", "--", "-n"],  # after `--`: a target, not an option
    ["--config", "results=runs/x-n"], ["--rerun-incomplete", "--keep-going"],
])
def test_a_command_line_that_runs_jobs_is_not_informational(argv):
    assert not informational_run(argv)


# ------------------------------------------------------------------------------------ end to end (tiny, 3 steps)
ONE_RUN = textwrap.dedent("""
    ablations:
      decoder_depth:
        title: Decoder depth
        notebook: notebooks/ablations/ablation.ipynb
        param: N_DEC_LAYERS
        field: n_dec_layers
        values: [1]
        setting: "dec{value}"
        reference: 1
""")


def _sweep(folder: Path, *extra: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "lego", "sweep", "--experiment", str(folder / "one.yaml"), "--only", "decoder_depth",
         "--preset", "tiny", "--data", str(folder / "boxes"), "--results", str(folder / "my results"),
         "--models", str(folder / "runs $(touch X)" / "models"), "--stems", str(folder / "stems"),
         "--max-steps", "3", "--eval-views", "1", "--cores", "2", *extra],
        cwd=ROOT, capture_output=True, text=True, timeout=600, env={**os.environ, "OMP_NUM_THREADS": "1"})


@pytest.fixture(scope="module")
def swept(tmp_path_factory) -> Path:
    """One tiny run swept through the workflow, its results folder a path with a space, its models (and so the jobs'
    experiment file and logs in it, which every job's shell line names), its models under one with `$(touch X)`."""
    if not sys.platform.startswith("linux"):
        pytest.skip("Snakemake's local executor")
    folder = tmp_path_factory.mktemp("sweep")
    make_r2n2_dataset(folder / "boxes")
    (folder / "one.yaml").write_text(ONE_RUN)
    proc = _sweep(folder)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return folder


def test_a_path_with_a_space_and_a_command_substitution_is_quoted(swept):
    for where in (ROOT, swept, swept / "runs $(touch X)", Path.cwd()):
        assert not (where / "X").exists(), where  # no shell ran `touch X`
    runs = swept / "runs $(touch X)"
    assert len(list((runs / "models").glob("*/cache.json"))) == 1 and len(list((runs / "models").glob("*/model.pt"))) == 1
    sweep = swept / "my results" / ".sweep"  # the jobs' experiment file and logs live with their results folder
    assert list((sweep / "logs").glob("model-*.log")) and (sweep / "experiment.json").is_file()
    assert (swept / "my results" / "decoder_depth" / "dec1-seed0" / "metrics.json").is_file()
    assert "## Decoder depth" in (swept / "my results" / "tables.md").read_text()


@pytest.mark.parametrize("only", [None, "decoder_depth"])
def test_the_tables_job_names_only_the_ablations_asked_for(swept, tmp_path, only):
    """Without --only the collect line has no --only (Snakemake's `:q` of "" is nothing, and `--only` once took the
    next option as its value: every `make tables` failed at its last job)."""
    proc = subprocess.run(
        [sys.executable, "-m", "lego", "sweep", "--experiment", str(swept / "one.yaml"), *(["--only", only] if only else []),
         "--preset", "tiny", "--data", str(swept / "boxes"), "--results", str(tmp_path / "r"),
         "--models", str(tmp_path / "runs" / "models"), "--dry-run", "--", "--printshellcmds"],
        cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    collect_line = next(line for line in proc.stdout.splitlines() if " -m lego collect " in line)
    options = shlex.split(collect_line.split(" -m lego collect ", 1)[1].split(" > ")[0])
    assert options[options.index("--preset") + 1] == "tiny"
    assert (options[options.index("--only") + 1] == only) if only else "--only" not in options


def test_a_truncated_metrics_json_is_listed_by_a_dry_run_and_remade_by_a_real_run(swept):
    metrics = swept / "my results" / "decoder_depth" / "dec1-seed0" / "metrics.json"
    good = json.loads(metrics.read_text())
    truncated = metrics.read_text()[:40]
    metrics.write_text(truncated)  # a write cut short

    dry = _sweep(swept, "--dry-run")
    assert dry.returncode == 0, dry.stdout[-3000:] + dry.stderr[-3000:]
    assert "redo     decoder_depth/dec1-seed0" in dry.stdout and "not readable JSON (truncated?)" in dry.stdout
    assert "1 runs (1 finished but made again)" in dry.stdout, dry.stdout
    assert metrics.read_text() == truncated  # a dry run moves nothing
    assert not (metrics.parent.parent / ".replaced").exists()

    real = _sweep(swept)
    assert real.returncode == 0, real.stdout[-3000:] + real.stderr[-3000:]
    remade = json.loads(metrics.read_text())  # complete again
    assert remade["params_hash"] == good["params_hash"] and remade["model"]["key"] == good["model"]["key"]
    assert remade["overall"] == good["overall"]  # the same model (reused, not retrained) evaluated the same way
    aside = list((metrics.parent.parent / ".replaced").glob("dec1-seed0.*/metrics.json"))
    assert [a.read_text() for a in aside] == [truncated]  # the damaged run folder kept, not deleted
    assert list((swept / "my results" / ".replaced").glob("tables.md.*"))  # the tables it was in made again too
    assert "decoder_depth" in (swept / "my results" / "tables.md").read_text()


def test_every_run_is_scored_on_the_confirmation_set_and_a_damaged_scoring_is_remade_alone(swept):
    run = swept / "my results" / "decoder_depth" / "dec1-seed0"
    metrics = json.loads((run / "metrics.json").read_text())
    report_written = (run / "metrics.json").stat().st_mtime_ns
    proc = _sweep(swept, "--confirmation", str(swept / "boxes"))  # the development data, as a stand-in
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    done = json.loads((run / "confirmation" / "evaluation.json").read_text())
    assert done["model_key"] == metrics["model"]["key"] and done["views"] == metrics["views"] == [1]
    assert (run / "confirmation" / "per_object.csv.gz").is_file()
    assert (run / "metrics.json").stat().st_mtime_ns == report_written  # scored, not reported or trained again
    assert "confirmation test set" in (swept / "my results" / "confirmation.md").read_text()

    (run / "confirmation" / "evaluation.json").write_text('{"model_key": "another"}')
    proc = _sweep(swept, "--confirmation", str(swept / "boxes"))
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "confirmation is not complete (scores model another" in proc.stdout + proc.stderr
    assert json.loads((run / "confirmation" / "evaluation.json").read_text()) == done  # the same model, scored again
    assert list((run / ".replaced").glob("confirmation.*/evaluation.json"))  # the damaged one kept
    assert (run / "metrics.json").stat().st_mtime_ns == report_written


def test_a_confirmation_set_that_is_not_there_is_one_line(swept):
    proc = _sweep(swept, "--confirmation", str(swept / "nowhere"), "--dry-run")
    assert proc.returncode == 1, proc.stdout[-3000:] + proc.stderr[-3000:]
    lines = [ln for ln in proc.stderr.splitlines() if "nowhere" in ln]
    assert lines and "no dataset there" in lines[0] and "Traceback" not in proc.stderr, proc.stderr[-2000:]


def test_a_scoring_stands_while_its_confirmation_set_is_not_there(tmp_path):
    """A fresh clone has the committed scorings and no confirmation set: they are complete (else every model would be
    trained again to score it again); once the set is there, its fingerprint decides."""
    from types import SimpleNamespace

    from lego.experiments import outputs

    run = SimpleNamespace(run_dir=tmp_path / "q12-seed0", model_key="m-key")
    folder = run.run_dir / outputs.CONFIRMATION_FOLDER
    folder.mkdir(parents=True)
    (folder / outputs.CONFIRMATION_DONE).write_text(json.dumps({"model_key": "m-key", "data_fingerprint": "5d4eaa25e9e4"}))
    (folder / "per_object.csv.gz").write_bytes(__import__("gzip").compress(b"object,iou\nchair/a,0.5\n"))
    assert outputs.confirmation_problem(run, "") is None  # the set is not there (yet)
    assert outputs.confirmation_problem(run, "5d4eaa25e9e4") is None
    assert "another confirmation set" in outputs.confirmation_problem(run, "000000000000")
    assert "scores model m-key, this plan trains m-other" in outputs.confirmation_problem(
        SimpleNamespace(run_dir=run.run_dir, model_key="m-other"), "")


def test_a_sweep_on_another_draw_names_the_command_that_pools_it():
    from lego.commands.sweep import pooling_hint

    hint = pooling_hint(Settings(preset="small", data="data/synthetic-small-draw2"))
    assert "`python -m lego collect --results results --preset small`" in hint and "results/confirmation.md" in hint
    assert "results/tiny-synthetic-tiny/" in pooling_hint(Settings(preset="tiny", data="data/synthetic-tiny-draw3"))
    assert pooling_hint(Settings(preset="small", data="data/synthetic-small")) is None
    assert pooling_hint(Settings(preset="small", data="/data/ShapeNet")) is None


def test_a_status_0_without_the_tables_is_one_line_and_a_failure_not_a_second_run(tmp_path, monkeypatch, capsys):
    """Snakemake decides what runs, once: its status 0 with the sweep's final outputs missing is said in one line and
    fails the sweep (it once ran Snakemake again, a second decider of "done")."""
    from lego.commands import workflow

    calls = []

    def engine(cmd, env, front=None):
        calls.append(cmd)
        return 0, None, ([], "")

    monkeypatch.setattr(workflow, "_run_engine", engine)
    monkeypatch.setattr(workflow, "unmade_final_outputs", lambda settings: [tmp_path / "results" / "tables.md"])
    s = Settings("tiny", str(tmp_path / "no-data"), results=str(tmp_path / "results"))
    rc = workflow._run_and_record(s, ["snakemake"], None, executor="local", cores=1, since=None,
                                  informational=False)
    err = capsys.readouterr().err.strip().splitlines()
    assert (rc, len(calls)) == (1, 1) and len(err) == 1
    assert err[0].endswith("expected the sweep's outputs (see its log under .snakemake/log)")
    # targets or options of the user's own (`-- ARGS`): Snakemake's status is taken as it is
    calls.clear()
    assert workflow._run_and_record(s, ["snakemake"], None, executor="local", cores=1, since=None,
                                    informational=False, whole_sweep=False) == 0 and len(calls) == 1
