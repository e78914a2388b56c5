"""Messages of the third round of faults (issue 34, item 12): each is one line that says what is wrong, no
traceback and no advice that does not fit (a checkpoint the user may not read is not "corrupt"; a cached model
that is damaged names the folder to remove; a 1024^3 voxel file names itself, not the whole dataset)."""

from __future__ import annotations

import json
import os
import pickle
import re
import resource
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from cli_helpers import assert_one_line, run
from PIL import Image

import lego.engine.checkpoint as checkpoint_module
from lego.base.errors import DataError
from lego.base.presets import resolve
from lego.commands.cli import build_parser
from lego.compute.fingerprint import model_key
from lego.data.shapenet import list_objects

CPU = ["--set", "accelerator=cpu", "--no-progress"]
ROOT = Path(__file__).resolve().parents[1]


def _unreadable(monkeypatch, *paths: Path) -> None:
    """`paths` as this process cannot read them: mode 000, and for root (whom the mode does not stop) `open` of them
    raising what the kernel gives any other user."""
    for path in paths:
        path.chmod(0)
    if os.geteuid() != 0:
        return
    real_open = open

    def refusing_open(file, *args, **kwargs):
        if Path(file) in paths:
            raise PermissionError(13, "Permission denied", str(file))
        return real_open(file, *args, **kwargs)

    monkeypatch.setattr(checkpoint_module, "open", refusing_open, raising=False)


def test_a_checkpoint_without_read_permission_says_so(capsys, monkeypatch, data, tmp_path, ckpt):
    model = tmp_path / "model.pt"
    shutil.copyfile(ckpt, model)
    last = tmp_path / "run" / "checkpoints" / "last.ckpt"
    last.parent.mkdir(parents=True)
    shutil.copyfile(ckpt, last)
    image = tmp_path / "view.png"
    Image.fromarray(np.zeros((137, 137, 4), np.uint8), "RGBA").save(image)
    _unreadable(monkeypatch, model, last)
    try:
        for argv, path in ((["eval", "--ckpt", model, "--data", data, "--out", tmp_path / "r.json"], model),
                           (["predict", "--ckpt", model, image, "--out", tmp_path / "p"], model),
                           (["train", "--preset", "tiny", *CPU, "--data", data, "--out", tmp_path / "run", "--resume"],
                            last)):
            code, err, _ = run(capsys, *argv)
            assert code == 1, (argv[0], err)
            assert_one_line(err, str(path), "cannot be read (Permission denied)", "permissions")
            assert "corrupt" not in err[0] and "not a lego checkpoint" not in err[0]
    finally:
        model.chmod(0o644)
        last.chmod(0o644)


def test_a_damaged_cached_model_names_the_folder_to_remove(data, tmp_path, ckpt):
    from lego.jobs.model_cache import train_or_load

    cfg = resolve("tiny", ["accelerator=cpu"])
    folder = tmp_path / "models" / model_key(cfg, data)
    folder.mkdir(parents=True)
    (folder / "cache.json").write_text(json.dumps({"key": folder.name, "train_seconds": 1.0}))
    (folder / "model.pt").write_bytes(Path(ckpt).read_bytes()[:1000])  # `truncate -s 1000`
    with pytest.raises(DataError) as err:
        train_or_load(cfg, data, tmp_path / "models", preset="tiny")
    message = str(err.value)
    assert message.startswith(f"{folder / 'model.pt'}: truncated or corrupt")
    assert message.endswith(f"remove {folder} to retrain it") and "\n" not in message


def _address_space(limit: int):
    def set_limit():
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    return set_limit


def test_train_under_a_small_address_space_is_one_line(data, tmp_path):
    """`ulimit -v 800000` (800 MB): torch's libraries cannot be mapped; one line, exit 1, no run folder."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    proc = subprocess.run([sys.executable, "-m", "lego", "train", "--preset", "tiny", *CPU, "--data", str(data),
                           "--out", str(tmp_path / "run")], cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=120, preexec_fn=_address_space(800 * 1024 * 1024))
    err = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == 1, proc.stderr
    assert_one_line(err, "out of memory while loading", "ulimit -v")
    assert not (tmp_path / "run").exists()


def test_one_huge_voxel_file_is_named_not_the_dataset(capsys, data, tmp_path):
    root = tmp_path / "data"
    shutil.copytree(data, root)
    first = list_objects(root, "train")[0]  # the file whose header the n_vox check reads first
    Path(first.voxel).write_bytes(b"#binvox 1\ndim 1024 1024 1024\ntranslate 0 0 0\nscale 1\ndata\n" + bytes([0, 255]) * 10)
    code, err, _ = run(capsys, "train", "--preset", "tiny", *CPU, "--data", root, "--out", tmp_path / "run")
    assert code == 1, err
    assert_one_line(err, str(first.voxel), "1024x1024x1024", "expected 32x32x32")
    assert "expected n_vox=1024" not in err[0]
    assert not (tmp_path / "run").exists()


def test_import_official_of_a_plain_pickle_prints_only_its_error(tmp_path):
    raw = tmp_path / "raw.ckpt"
    raw.write_bytes(pickle.dumps({"state_dict": {}}, protocol=4))  # torch warns about protocol 4 before failing
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    proc = subprocess.run([sys.executable, "-m", "lego", "import-official", "--variant", "m", str(raw),
                           "--out", str(tmp_path / "out.pt")], cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=120)
    err = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == 1
    assert_one_line(err, str(raw))
    assert "UserWarning" not in proc.stderr
    assert not (tmp_path / "out.pt").exists()


def _documented_commands(prefix: str) -> list[tuple[Path, str]]:
    pages = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    found = []
    for page in pages:
        for line in page.read_text().splitlines():
            match = re.search(rf"python -m lego ({prefix}[^`#]*)", line)
            if match:
                found.append((page, match.group(1).strip()))
    return found


def test_documented_data_check_commands_parse():
    """`docs/cluster.md` had `data check --data ROOT`: the root is positional."""
    commands = _documented_commands("data check")
    assert commands, "no `python -m lego data check` in the docs"
    for page, command in commands:
        try:
            args = build_parser().parse_args(shlex.split(command))
        except SystemExit:
            pytest.fail(f"{page.name}: `python -m lego {command}` is refused by the parser")
        assert args.root and not args.root.startswith("-")


def test_a_snakemake_option_it_refuses_is_one_line(capsys, data, tmp_path):
    code, err, _ = run(capsys, "sweep", "--preset", "tiny", "--data", data, "--results", tmp_path / "results",
                       "--models", tmp_path / "models", "--only", "main_results", "--cores", "1", "--", "--bogus-flag")
    assert code == 2
    assert_one_line(err, "--bogus-flag", "Snakemake refused it", "unrecognized arguments")
    assert not (tmp_path / "results").exists() and not (tmp_path / "models").exists()
    from lego.commands import snakemake_args

    snakemake_args.check(["--cores", "1", "--forcerun", "model", "--dry-run"], ["--forcerun", "model"])  # accepted


ENTRY = """ablations:
  my_count:
    title: Mine
    notebook: notebooks/ablations/ablation.ipynb
    param: N_QUERIES
    {key}: {field}
    values: [2, 3]
    setting: "q{{value}}"
    label: "{{value}} queries"
"""


@pytest.mark.parametrize("how, cause", [
    ("bogus", "'bogus' was unexpected"),
    ("key", "'feild' was unexpected"),
    ("field", "'n_querys' is not a config field"),
], ids=["unknown-setting", "misspelt-entry-key", "misspelt-field"])
def test_snakemakes_own_validation_error_is_the_cause_in_a_few_lines(tmp_path, how, cause):
    """Issue 42, item 4: `snakemake -n --config bogus=1` printed 437 lines (the whole schema and config, the cause on
    line 4); a misspelt entry key 109; a misspelt `field` a traceback ending in common.smk. The workflow validates
    with the project's own one-line messages (workflow/rules/common.smk)."""
    if how == "bogus":
        args = ["--config", "bogus=1"]
    else:
        mine = tmp_path / "mine.yaml"
        mine.write_text(ENTRY.format(key="feild" if how == "key" else "field",
                                     field="n_querys" if how == "field" else "n_queries"))
        args = ["--configfile", str(mine)]
    from lego.base.paths import project_root

    done = subprocess.run([sys.executable, "-m", "snakemake", "-n", "--cores", "1", *args], cwd=project_root(),
                          capture_output=True, text=True, timeout=300)
    lines = [line for line in (done.stdout + done.stderr).splitlines() if line.strip()]
    assert done.returncode == 2, lines
    assert len(lines) <= 4, lines  # Snakemake's own two lines (its profile, the config extended), then the cause
    assert cause in lines[-1] and lines[-1].startswith("snakemake: error: "), lines
    assert not any("Traceback" in line or line.lstrip().startswith("File ") for line in lines), lines


def test_a_bad_experiment_file_breaks_only_the_commands_that_read_it(tmp_path):
    """Issue 42, item 4: the experiment file was validated when lego.experiments.ablations was imported, so
    `LEGO_EXPERIMENT=bad.yaml python -m lego train --help` (and every other command) died with a traceback."""
    bad = tmp_path / "bad.yaml"
    bad.write_text("preset: small\nablations:\n  x: {title: One}\n")
    env = {**os.environ, "LEGO_EXPERIMENT": str(bad)}
    helped = subprocess.run([sys.executable, "-m", "lego", "train", "--help"], env=env, capture_output=True,
                            text=True, timeout=120)
    assert helped.returncode == 0 and "usage:" in helped.stdout and not helped.stderr.strip(), helped.stderr
    swept = subprocess.run([sys.executable, "-m", "lego", "sweep", "--dry-run"], env=env, capture_output=True,
                           text=True, timeout=120)
    err = [line for line in swept.stderr.splitlines() if line.strip()]
    assert swept.returncode == 2 and len(err) == 1, swept.stderr
    assert str(bad) in err[0] and "ablations.x" in err[0] and "'notebook' is a required property" in err[0], err
