"""Folders a sweep cannot write (issue 42, item 1): a read-only or unwritable results, models or stems folder is one
line naming it, before Snakemake starts (an empty read-only results folder ended in Snakemake's WorkflowError and a
25-line traceback; finished results on a read-only mount in "Nothing to be done" and a bare OSError traceback from
the run record), and a write that a folder refuses later is one line too, never a traceback.

Read-only folders are made in ways that hold for root: a read-only bind mount where this process may mount, else
the immutable attribute (`chattr +i`), else (not root) the folder's mode; the test is skipped where none works.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from cli_helpers import assert_one_line, run

from lego.base import atomic

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="Linux mounts and file attributes")


def _quiet(*argv: str) -> bool:
    return subprocess.run(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL).returncode == 0


@contextlib.contextmanager
def read_only(folder: Path):
    """`folder` (made) read-only for this process, root included, for the block."""
    folder.mkdir(parents=True, exist_ok=True)
    if os.geteuid() != 0:
        mode = folder.stat().st_mode
        folder.chmod(0o555)
        try:
            yield folder
        finally:
            folder.chmod(mode)
        return
    if shutil.which("mount") and _quiet("mount", "--bind", str(folder), str(folder)):
        try:
            if _quiet("mount", "-o", "remount,ro,bind", str(folder)):
                yield folder
                return
        finally:
            _quiet("umount", str(folder))
    if shutil.which("chattr") and _quiet("chattr", "+i", str(folder)):
        try:
            yield folder
        finally:
            _quiet("chattr", "-i", str(folder))
        return
    pytest.skip("no way to make a folder read-only for root here (no mount, no chattr +i)")


def _cannot_write(folder: Path) -> bool:
    try:
        (folder / ".probe").write_text("")
    except OSError:
        return True
    (folder / ".probe").unlink()
    return False


def sweep(capsys, data, tmp_path, **folders):
    paths = {"results": tmp_path / "results", "models": tmp_path / "models", "stems": tmp_path / "stems", **folders}
    argv = ["sweep", "--preset", "tiny", "--data", data, "--only", "weight_sharing", "--max-steps", "2",
            "--eval-views", "1", "--cores", "1"]
    for name, path in paths.items():
        argv += [f"--{name}", path]
    return run(capsys, *argv)


def test_an_empty_read_only_results_folder_is_one_line_before_the_run(capsys, data, tmp_path):
    with read_only(tmp_path / "ro") as ro:
        assert _cannot_write(ro)
        code, err, out = sweep(capsys, data, tmp_path, results=ro)
    assert code == 2, (err, out)
    assert_one_line(err, f"--results {ro}", "cannot write", "expected a writable folder")
    assert "Snakemake" not in out and "SNAKEMAKE" not in out  # refused before the engine started
    assert not (tmp_path / "models").exists() and not (tmp_path / "stems").exists()


def test_finished_results_on_a_read_only_folder_are_one_line_not_a_traceback(capsys, data, tmp_path):
    """What a sweep leaves: its run folders and tables (here written by hand; the refusal comes before any of them is
    read). It was "Nothing to be done", then an OSError traceback from write_run_record."""
    ro = tmp_path / "ro"
    run_dir = ro / "weight_sharing" / "vanilla-seed0"
    run_dir.mkdir(parents=True)
    atomic.write_json(run_dir / "metrics.json", {"ablation": "weight_sharing", "overall": {}})
    (ro / "tables.md").write_text("the finished sweep's tables\n")
    with read_only(ro):
        code, err, out = sweep(capsys, data, tmp_path, results=ro)
    assert code == 2, (err, out)
    assert_one_line(err, f"--results {ro}", "cannot write")
    assert "Nothing to be done" not in out
    assert (ro / "tables.md").read_text() == "the finished sweep's tables\n"


@pytest.mark.parametrize("which", ["models", "stems"])
def test_a_read_only_models_or_stems_folder_is_one_line_before_the_run(capsys, data, tmp_path, which):
    with read_only(tmp_path / "ro") as ro:
        code, err, out = sweep(capsys, data, tmp_path, **{which: ro / which})  # under it: it cannot be made
    assert code == 2, (err, out)
    assert_one_line(err, f"--{which} {ro / which}", f"cannot write in {ro}")
    assert not (tmp_path / "results").exists()


def test_a_write_a_read_only_folder_refuses_is_one_line_naming_the_file(tmp_path):
    """The temporary file's removal, refused by the same read-only folder, used to replace the write's error with
    its own: an OSError naming a .tmp file nobody asked for."""
    from lego.base.errors import WriteError

    with read_only(tmp_path / "ro") as ro:
        with pytest.raises(WriteError) as caught:
            atomic.write_json(ro / "RUN_RECORD.json", {})
    message = str(caught.value)
    assert message.startswith(f"{ro / 'RUN_RECORD.json'}: cannot be written (") and ".tmp" not in message, message
    assert "\n" not in message and not list((tmp_path / "ro").iterdir())


def test_a_permission_error_the_checks_did_not_catch_is_one_line(capsys, tmp_path, monkeypatch):
    """An error of a folder that became read-only while a command ran reaches the user as one line naming the file."""
    from lego.commands import cli

    def refused(args):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(tmp_path / "RUN_RECORD.json"))

    parser = cli.build_parser()
    monkeypatch.setattr(cli, "build_parser", lambda: parser)
    parser._subparsers._group_actions[0].choices["info"].set_defaults(func=refused)
    code, err, _ = run(capsys, "info", "--preset", "tiny")
    assert code == 1
    assert_one_line(err, str(tmp_path / "RUN_RECORD.json"), "Read-only file system", "expected")


def test_relative_folders_that_start_with_a_dash_reach_every_program_as_paths(tmp_path):
    """Issue 42, item 2: `--results=-dash/results` reached Snakemake as an option (`--configfile -dash/...`: 119 lines
    of usage, exit 2) and `--data=-dash/synthetic-tiny` the dataset job (`data synth --out -dash/...`: "--out: expected
    one argument"). A sweep from the project root (where relative paths stay relative) with all four folders so named
    runs to its tables."""
    from lego.base.paths import project_root

    root = project_root()
    dash = f"-lego-test-{os.getpid()}"
    env = {**os.environ, "LEGO_TINY": "", "OMP_NUM_THREADS": "1"}
    try:
        argv = [sys.executable, "-m", "lego", "sweep", "--preset", "tiny", f"--data={dash}/data/synthetic-tiny",
                f"--results={dash}/results", f"--models={dash}/models", f"--stems={dash}/stems", "--only",
                "weight_sharing", "--max-steps", "2", "--eval-views", "1", "--cores", "2"]
        done = subprocess.run(argv, cwd=root, env=env, capture_output=True, text=True, timeout=400)
        out = done.stdout + done.stderr
        assert done.returncode == 0, out[-3000:]
        assert "expected one argument" not in out and "expected at least one argument" not in out
        assert (root / dash / "results" / "tables.md").is_file(), out[-3000:]
        assert (root / dash / "data" / "synthetic-tiny").is_dir() and list((root / dash / "models").glob("*/cache.json"))
    finally:
        shutil.rmtree(root / dash, ignore_errors=True)


def _tree(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_collect_refuses_a_dataset_folder_and_writes_nothing_into_it(capsys, tmp_path):
    """Issue 42, item 5: `lego collect --results DATASET` wrote 15 tables and figures into the dataset."""
    from data_fixtures import make_r2n2_dataset

    data = make_r2n2_dataset(tmp_path / "boxes")
    before = _tree(data)
    code, err, _ = run(capsys, "collect", "--results", data)
    assert code == 2
    assert_one_line(err, f"--results {data}", "is a dataset (it holds ShapeNet.json)", "expected the folder of a sweep")
    assert _tree(data) == before


def test_collect_refuses_a_folder_with_no_runs_and_no_tables(capsys, tmp_path):
    (tmp_path / "notes").mkdir()
    (tmp_path / "notes" / "todo.txt").write_text("mine\n")
    code, err, _ = run(capsys, "collect", "--results", tmp_path / "notes")
    assert code == 2
    assert_one_line(err, "holds no run folders", "expected the results folder of a sweep")
    assert [p.name for p in (tmp_path / "notes").iterdir()] == ["todo.txt"]


def test_stem_writes_into_its_out_folder_and_checks_it_first(capsys, tmp_path):
    """Issue 42, item 5: `lego stem` had no output option in its usage line and wrote into the checkout's runs/stems
    (its `--cache` was undocumented as the output); now --out DIR, checked before the pretraining starts."""
    from data_fixtures import make_r2n2_dataset

    data = make_r2n2_dataset(tmp_path / "boxes")
    common = ["stem", "--preset", "tiny", "--data", data, "--set", "stem_steps=2", "--set", "batch_size=4",
              "--set", "accelerator=cpu", "--no-progress"]
    with read_only(tmp_path / "ro") as ro:
        code, err, _ = run(capsys, *common, "--out", ro / "stems")
    assert code == 2
    assert_one_line(err, f"--out {ro / 'stems'}", "cannot write")
    code, err, _ = run(capsys, *common, "--out", data / "ShapeNetVox32" / "stems")
    assert code == 2 and "an input of this command" in err[0], err
    code, err, out = run(capsys, *common, "--out", tmp_path / "my-stems")
    assert code == 0, err
    made = json.loads(out.strip().splitlines()[-1])
    assert Path(made["folder"]).parent == tmp_path / "my-stems" and (Path(made["folder"]) / "stem.json").is_file()
