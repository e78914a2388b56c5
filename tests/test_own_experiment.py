"""A researcher's own experiment, one step off the tested path: the entry checked before anything runs, its results
kept apart from the committed ones, relative paths taken from the working directory, and the same entry swept into a
second results folder over one models folder training nothing again (issue "Your own experiment, off the tested
path")."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from data_fixtures import make_r2n2_dataset
from tiny_sweeps import ENC_DEPTH, ROOT, snakemake_jobs, sweep

from lego.base.errors import Busy, UsageError
from lego.base.paths import cli_path, project_root
from lego.commands import sweep_lock
from lego.experiments import experiment_file
from lego.experiments.plan import Settings

ENTRY = ENC_DEPTH


def _load(tmp_path: Path, text: str, name: str = "mine.yaml", **overrides) -> dict:
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return experiment_file.load(path, **overrides)


def _error(tmp_path: Path, text: str) -> str:
    with pytest.raises(UsageError) as err:
        _load(tmp_path, text)
    message = str(err.value)
    assert "\n" not in message and "mine.yaml" in message, message  # one line, naming the file
    return message


# ------------------------------------------------------------------------------------ the entry, checked first
@pytest.mark.parametrize("name", ["..", "-rf", "$(touch X)", '""', "x(y", "a/b", "1st"])
def test_an_ablation_name_that_is_no_folder_name_is_refused(tmp_path, name):
    message = _error(tmp_path, ENTRY.replace("enc_depth:", f"'{name}':" if name != '""' else '"":'))
    assert "not an ablation name" in message


def test_a_misspelt_field_names_the_entry_and_the_closest_field(tmp_path):
    message = _error(tmp_path, ENTRY.replace("field: n_enc_layers", "field: n_enc_layer"))
    assert "ablations.enc_depth.field" in message and "'n_enc_layers'" in message and "--set" not in message
    assert "overrides" in _error(tmp_path, ENTRY + "    overrides: {lrr: 0.1}\n")


def test_a_value_listed_twice_is_refused_not_collapsed(tmp_path):
    assert "listed twice" in _error(tmp_path, ENTRY.replace("values: [1, 2]", "values: [1, 2, 1]"))


def test_the_reference_is_the_first_arm_unless_given_and_must_be_a_value(tmp_path):
    assert _load(tmp_path, ENTRY)["ablations"]["enc_depth"]["reference"] == 1
    assert _load(tmp_path, ENTRY + "    reference: 2\n")["ablations"]["enc_depth"]["reference"] == 2
    assert "reference: 3 is not one of its values" in _error(tmp_path, ENTRY + "    reference: 3\n")
    # the shipped opt-in entry had none: every report failed ("SCHEME=None is not one of its values")
    assert experiment_file.load()["ablations"]["decoding_patches"]["reference"] == "naive"


# ------------------------------------------------------------------------------------ results that stay apart
def test_a_users_experiment_writes_to_its_own_results_folder(tmp_path):
    assert _load(tmp_path, ENTRY)["results"] == "results/experiments/mine"
    assert _load(tmp_path, ENTRY, preset="tiny", data="data/synthetic-tiny")["results"] \
        == "results/experiments/mine-tiny-synthetic-tiny"
    assert experiment_file.load()["results"] == ""  # the committed experiment: results/ (lego.experiments.plan)
    assert Settings.from_config(experiment_file.load()).results == "results"


def test_the_committed_results_are_refused_to_a_users_experiment(tmp_path):
    mine = tmp_path / "mine.yaml"
    mine.write_text(ENTRY)
    with pytest.raises(UsageError, match="committed results are written only by config/config.yaml"):
        experiment_file.check_results_owner("results", mine)
    experiment_file.check_results_owner("results", None)  # the committed experiment: allowed
    experiment_file.check_results_owner(tmp_path / "r", mine)  # another folder: allowed
    experiment_file.check_results_owner("results", "results/.sweep/experiment.json")  # a sweep's own file


def test_a_relative_path_on_the_command_line_means_the_working_directory(tmp_path, monkeypatch):
    assert cli_path("results/x") == "results/x" or Path.cwd() != project_root()  # from the root: as given
    monkeypatch.chdir(tmp_path)
    assert cli_path("x y/models") == str(tmp_path / "x y" / "models")
    assert cli_path("/abs/path") == "/abs/path"
    monkeypatch.chdir(project_root())
    assert cli_path("results/x") == "results/x"


def test_two_sweeps_over_one_models_folder_are_refused_in_one_line(tmp_path):
    one = Settings(preset="tiny", data="data/synthetic-tiny", results=str(tmp_path / "A"), models=str(tmp_path / "m"),
                   stems=str(tmp_path / "s"))
    other = Settings(preset="tiny", data="data/synthetic-tiny", results=str(tmp_path / "B"), models=str(tmp_path / "m"),
                     stems=str(tmp_path / "s2"))
    with sweep_lock.take_all(one):
        with pytest.raises(Busy) as err:
            with sweep_lock.take_all(other):
                pass
        assert str(err.value).startswith(f"--models {tmp_path / 'm'}: another sweep") and "\n" not in str(err.value)
        with pytest.raises(Busy):  # and nothing of the refused one is left held
            with sweep_lock.take_all(other):
                pass
    with sweep_lock.take_all(other):  # released with the first
        pass


# ------------------------------------------------------------------------------------ two results folders, one models
_sweep, _jobs = sweep, snakemake_jobs


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> Path:
    if not sys.platform.startswith("linux"):
        pytest.skip("Snakemake's local executor")
    folder = tmp_path_factory.mktemp("own")
    make_r2n2_dataset(folder / "boxes")
    (folder / "depth.yaml").write_text(textwrap.dedent(ENTRY))
    proc = _sweep(folder, str(folder / "r.1"))
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert {"model": 2, "report": 2}.items() <= _jobs(proc.stdout + proc.stderr).items()
    return folder


def test_a_second_results_folder_over_the_same_models_trains_nothing(folder):
    """`r.1` and `r_1` once shared one experiment file (and so wrote into each other's folder) and every model of the
    second was trained again ("Params have changed ... before: runs/experiments/..._1.json")."""
    dry = _sweep(folder, str(folder / "r_1"), "--dry-run")
    assert dry.returncode == 0, dry.stdout[-3000:] + dry.stderr[-3000:]
    planned = _jobs(dry.stdout + dry.stderr)
    assert "model" not in planned and "stem" not in planned and planned.get("report") == 2, planned
    real = _sweep(folder, str(folder / "r_1"))
    assert real.returncode == 0, real.stdout[-3000:] + real.stderr[-3000:]
    ran = _jobs(real.stdout + real.stderr)
    assert ran == planned, (ran, planned)  # the dry run's plan is Snakemake's, and the real run's
    assert "Params have changed" not in real.stdout + real.stderr
    for results in ("r.1", "r_1"):  # each folder its own experiment file and job logs
        sweep = folder / results / ".sweep"
        assert (sweep / "experiment.json").is_file()
        assert experiment_file.read(sweep / "experiment.json")["results"] == str(folder / results)
        assert list((sweep / "logs").glob("report-*.log"))
    assert not list((folder / "r_1" / ".sweep" / "logs").glob("model-*.log"))  # trained once, in r.1's sweep
    record = (folder / "r_1" / "RUN_RECORD.md").read_bytes()
    assert b"CPU instruction set used by torch" in record
    again = _sweep(folder, str(folder / "r_1"))  # nothing to do: no committed file may change (a fresh clone's case)
    assert again.returncode == 0 and "Nothing to be done" in again.stdout + again.stderr
    assert "left as it is (this invocation made no output)" in again.stdout
    assert (folder / "r_1" / "RUN_RECORD.md").read_bytes() == record


def test_a_sweep_from_another_working_directory_writes_where_its_paths_say(folder, tmp_path):
    """`--results 'x y/results'` from elsewhere once made a folder inside the checkout."""
    proc = _sweep(folder, "x y/results", cwd=tmp_path)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert (tmp_path / "x y" / "results" / "tables.md").is_file()
    assert not (ROOT / "x y").exists()
    assert "model" not in _jobs(proc.stdout + proc.stderr)  # the same models folder: nothing trained again


# ------------------------------------------------------------------------------------ sweep-wide settings, paper scale
def _plan(tmp_path: Path, **overrides):
    from lego.experiments.plan import Plan

    data = tmp_path / "data"
    data.mkdir(exist_ok=True)
    (data / "ShapeNet.json").write_text('[{"taxonomy_id": "03001627", "train": ["a"], "test": ["b"]}]')
    config = experiment_file.load(None, data=str(data), results=str(tmp_path / "r"), confirmation="", **overrides)
    return Plan.build(Settings.from_config(config))


def test_a_sweep_wide_set_reaches_every_run_and_a_varied_field_is_refused(tmp_path):
    from lego.experiments import ablations

    try:
        plan = _plan(tmp_path, preset="tiny", only=["query_count"], set={"lr": 0.005})
        assert {r.config.lr for r in plan.runs} == {0.005}
        assert {r.config.n_queries for r in plan.runs} == {2, 3, 4, 6, 8, 12, 16}  # the arms still vary theirs
        with pytest.raises(UsageError, match=r"--set n_queries: every ablation arm sets it"):
            experiment_file.load(None, set={"n_queries": 6})
        with pytest.raises(UsageError, match=r"set.lrr: not a config field.*'lr'"):
            _load(tmp_path, "set: {lrr: 0.1}\n")
    finally:
        ablations.use(experiment_file.load())  # the committed experiment for the other tests


def test_the_paper_scale_sweep_trains_on_the_imagenet_vgg16_or_says_where_its_weights_go(tmp_path, monkeypatch):
    """The documented cluster sweep once planned a frozen, randomly initialised VGG16, which nothing could change."""
    from lego.base.errors import DataError
    from lego.commands import sweep
    from lego.experiments import ablations
    from lego.model import backbone

    try:
        plan = _plan(tmp_path, preset="paper-m", only=["query_count", "main_results"])
        assert all(r.config.backbone == "vgg16" and r.config.pretrained_backbone and r.config.freeze_backbone
                   for r in plan.runs)  # -M and -S alike, as in the paper (§3.1)
        weights = tmp_path / "hub" / "vgg16-397923af.pth"
        monkeypatch.setattr(backbone, "vgg16_weights_location", lambda: ("https://x/vgg16-397923af.pth", weights))
        with pytest.raises(DataError) as err:
            sweep.check_pretrained_backbone(plan.settings)
        assert str(weights) in str(err.value) and "pretrained_backbone=false" in str(err.value)
        weights.parent.mkdir()
        weights.write_bytes(b"weights")
        sweep.check_pretrained_backbone(plan.settings)  # there: no complaint
        random_stem = _plan(tmp_path, preset="paper-m", only=["query_count"], set={"pretrained_backbone": False})
        assert not any(r.config.pretrained_backbone for r in random_stem.runs)  # asked for explicitly
        assert _plan(tmp_path, preset="small", only=["query_count"]).runs[0].config.backbone == "cnn"
    finally:
        ablations.use(experiment_file.load())


def test_only_the_trainings_of_a_gpu_preset_go_to_the_gpu_partition():
    from lego.commands import workflow

    def command(preset: str) -> list[str]:
        s = Settings(preset=preset, data="data/ShapeNet")
        return workflow.snakemake_command(s, executor="slurm", slurm_partition="cpu", slurm_gpu_partition="gpu",
                                          config=["--configfile", "F"])

    paper = command("paper-m")
    assert paper[paper.index("--default-resources") + 1] == "slurm_partition=cpu"  # reports, tables, baselines
    assert paper[paper.index("--set-resources") + 1] == "model:slurm_partition=gpu"
    assert "--set-resources" not in command("small")  # a CPU preset's trainings need no GPU


def test_a_users_table_is_written_for_its_own_entry_not_for_the_papers(folder):
    """A user's table was headed "training views", cited `paper_tables/.csv` and compared with "the paper's choice"."""
    table = (folder / "r.1" / "enc_depth.md").read_text()
    assert "| n_enc_layers |" in table and "| training views |" not in table  # the header from the entry
    assert "paper_tables/.csv" not in table and "this ablation has no paper table" in table
    assert "against the reference, 1 encoder layers" in table and "the paper's choice" not in table
    assert "Only 3 test objects" in table  # tiny: one test object per category, and the table says what that means


# ------------------------------------------------------------------------------------ grids, per-entry views
GRID = """
ablations:
  scheme_by_queries:
    title: Scheme by query count
    notebook: notebooks/ablations/ablation.ipynb
    param: ARM
    grid: {scheme: [lego, naive_nar], n_queries: [6, 12]}
    setting: "{scheme}-q{n_queries}"
    eval_views: "1,2"
"""


def test_a_grid_is_one_entry_and_a_field_a_scheme_does_not_read_makes_no_second_model(tmp_path):
    from lego.experiments import ablations

    try:
        config = _load(tmp_path, GRID, preset="tiny", only=["scheme_by_queries"])
        abl = ablations.from_entry("scheme_by_queries", config["ablations"]["scheme_by_queries"])
        assert [a.setting for a in abl.arms] == ["lego-q6", "lego-q12", "naive_nar-q6", "naive_nar-q12"]
        assert abl.arms[2].label == "scheme=naive_nar, n_queries=6" and abl.row_header == "scheme × n_queries"
        assert abl.reference == "lego-6"  # the first arm
        plan = _plan(tmp_path, preset="tiny", only=["scheme_by_queries"],
                     **{k: v for k, v in config.items() if k == "ablations"})
        assert {r.params["EVAL_VIEWS"] for r in plan.runs} == {"1,2"}  # its own view counts, not the sweep's nine
        keys = {r.run_id: r.model_key for r in plan.runs}
        assert keys["naive_nar-q6-seed0"] == keys["naive_nar-q12-seed0"]  # Naive-nAR reads no query count: one training
        assert keys["naive_nar-q6-seed0"].startswith("m-naive_nar-tv4-seed0-")  # and its key names none
        assert keys["lego-q6-seed0"] != keys["lego-q12-seed0"]
        assert len(plan.models) == 3
        assert "is not one of the grid's fields" in _error(tmp_path, GRID.replace("{scheme}-q{n_queries}", "{x}"))
        assert "'n_querie' is not a config field" in _error(tmp_path, GRID.replace("n_queries: [6", "n_querie: [6"))
    finally:
        ablations.use(experiment_file.load())


def test_a_key_recorded_before_the_prefix_named_only_what_is_read_is_the_same_model():
    from lego.compute.fingerprint import same_model

    assert same_model("m-naive_nar-q12-tv4-seed0-42bdbe3b45a1", "m-naive_nar-tv4-seed0-42bdbe3b45a1")
    assert not same_model("m-naive_nar-q12-tv4-seed0-42bdbe3b45a1", "m-naive_nar-tv4-seed0-42bdbe3b45a2")
    assert not same_model(None, "m-lego-q12-tv4-seed0-x") and not same_model("another", "m-lego-q12-tv4-seed0-x")


def test_the_opt_in_decoding_patches_entry_regenerates_end_to_end(folder, tmp_path):
    """It had no `reference`, and every report failed ("SCHEME=None is not one of its values")."""
    proc = subprocess.run(
        [sys.executable, "-m", "lego", "sweep", "--only", "decoding_patches", "--preset", "tiny",
         "--data", str(folder / "boxes"), "--results", str(tmp_path / "r"), "--models", str(tmp_path / "models"),
         "--stems", str(tmp_path / "stems"), "--max-steps", "3", "--eval-views", "1", "--cores", "2"],
        cwd=ROOT, capture_output=True, text=True, timeout=600, env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    table = (tmp_path / "r" / "decoding_patches.md").read_text()
    assert "Naive-nAR (4³ patches)" in table and "| failed" not in table
    assert "against the paper's choice, Naive (4³ patches)" in table  # the first arm, the reference


def test_a_grid_entry_runs_through_the_workflow_to_its_table(folder, tmp_path):
    """The jobs read the sweep's experiment file back: a grid's fields keep the order they were written in (the file
    once sorted them, and every job saw other arm values than the front)."""
    (tmp_path / "grid.yaml").write_text(textwrap.dedent(GRID))
    proc = subprocess.run(
        [sys.executable, "-m", "lego", "sweep", "--experiment", str(tmp_path / "grid.yaml"), "--only",
         "scheme_by_queries", "--preset", "tiny", "--data", str(folder / "boxes"), "--results", str(tmp_path / "r"),
         "--models", str(tmp_path / "models"), "--stems", str(tmp_path / "stems"), "--max-steps", "3", "--cores", "2"],
        cwd=ROOT, capture_output=True, text=True, timeout=600, env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert _jobs(proc.stdout + proc.stderr).get("model") == 3  # Naive-nAR's two query counts: one training
    table = (tmp_path / "r" / "scheme_by_queries.md").read_text()
    assert "| scheme × n_queries |" in table and "scheme=naive_nar, n_queries=12" in table and "| failed" not in table


@pytest.mark.parametrize("argv", [["collect", "--results", "mine"], ["data", "check", "mine"]])
def test_every_command_takes_a_relative_path_from_the_working_directory(tmp_path, argv):
    """`data synth`, `data check` and `train --out` did; `collect` and `sweep` took it from the checkout (one place
    now: lego.commands.cli.relative_to_working_directory)."""
    proc = subprocess.run([sys.executable, "-m", "lego", *argv], cwd=tmp_path, capture_output=True, text=True,
                          timeout=120)
    said = proc.stdout + proc.stderr
    assert proc.returncode != 0 and str(tmp_path / "mine") in said, said
    assert not (ROOT / "mine").exists()
