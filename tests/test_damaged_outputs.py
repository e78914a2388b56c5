"""Present is not done: every kind of output the workflow makes is checked for being whole (lego.experiments.outputs),
and a damaged one is moved aside (kept, never deleted) and made again by the next sweep: a truncated per-object file,
baselines file, figure or HTML page, an empty tables.md, a table file deleted, a run folder without its notebook, a
truncated cache.json, a model.pt with bytes flipped inside a tensor. A table edited by hand is kept, not overwritten."""

from __future__ import annotations

import gzip
import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from data_fixtures import make_r2n2_dataset
from tiny_sweeps import ENC_DEPTH, ROOT, sweep

from lego.compute.fingerprint import WEIGHTS_CHECKSUM, file_sha256
from lego.experiments import outputs

ENTRY = ENC_DEPTH


# ------------------------------------------------------------------------------------ each kind, alone
def _cut(path: Path, keep: float = 0.5) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])


def test_a_whole_file_of_each_kind_passes_and_a_cut_one_does_not(tmp_path):
    whole = {
        "a.json": json.dumps({"x": list(range(100))}).encode(),
        "a.ipynb": json.dumps({"cells": [], "metadata": {}, "nbformat": 4}).encode(),
        "a.csv.gz": gzip.compress(("a,b\n" + "1,2\n" * 5000).encode()),
        "a.csv": b"a,b\n" + b"10,20\n" * 3,
        "a.html": b"<html><body>" + b"x" * 10000 + b"</body></html>\n",
        "a.md": b"## A table\n",
    }
    from PIL import Image

    Image.new("RGB", (64, 64), (200, 10, 10)).save(tmp_path / "a.png")
    for name, data in whole.items():
        (tmp_path / name).write_bytes(data)
    for path in sorted(tmp_path.iterdir()):
        assert outputs.file_problem(path) is None, path
        _cut(path)
        why = outputs.file_problem(path)
        assert why is not None and path.name in why, (path, why)
        path.write_bytes(b"")
        assert outputs.file_problem(path) is not None, path
        path.unlink()
        assert "missing" in outputs.file_problem(path)


def test_a_run_folder_must_hold_what_a_finished_report_leaves(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    for name in ("status.json", "config.json"):
        (run / name).write_text("{}")
    (run / "notebook.ipynb").write_text('{"cells": []}')
    (run / "per_object.csv.gz").write_bytes(gzip.compress(b"a,b\n1,2\n"))
    assert outputs.run_folder_problem(run) is None
    (run / "status.json").unlink()  # a report stopped after its metrics.json, before its status.json
    assert "status.json is missing (its report was stopped before it ended)" == outputs.run_folder_problem(run)


# ------------------------------------------------------------------------------------ through the workflow
def _sweep(folder: Path, *extra: str) -> subprocess.CompletedProcess:
    return sweep(folder, folder / "results", *extra)


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> Path:
    if not sys.platform.startswith("linux"):
        pytest.skip("Snakemake's local executor")
    folder = tmp_path_factory.mktemp("damaged")
    make_r2n2_dataset(folder / "boxes")
    (folder / "depth.yaml").write_text(textwrap.dedent(ENTRY))
    proc = _sweep(folder)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return folder


def test_every_kind_of_damage_is_found_and_made_again(folder):
    results = folder / "results"
    enc1, enc2 = results / "enc_depth" / "enc1-seed0", results / "enc_depth" / "enc2-seed0"
    per_object = (enc1 / "per_object.csv.gz").read_bytes()
    baselines = next((results / "baselines").glob("*.csv.gz"))
    figure = results / "figures" / "enc_depth.png"
    _cut(enc1 / "per_object.csv.gz")  # collect once failed with a 62-line traceback
    (enc2 / "notebook.ipynb").unlink()
    _cut(baselines)  # every later report once failed
    _cut(figure)
    (results / "enc_depth.csv").unlink()
    model = json.loads((enc2 / "metrics.json").read_text())["model"]["key"]
    cache = folder / "models" / model
    assert json.loads((cache / "cache.json").read_text())[WEIGHTS_CHECKSUM] == file_sha256(cache / "model.pt")

    dry = _sweep(folder, "--dry-run")
    assert dry.returncode == 0, dry.stdout[-3000:] + dry.stderr[-3000:]
    said = dry.stdout + dry.stderr
    for why in ("per_object.csv.gz is not readable", "notebook.ipynb is missing", f"{baselines.name} is not readable"):
        assert why in said, why
    assert (enc1 / "per_object.csv.gz").read_bytes() != per_object  # a dry run moves nothing

    real = _sweep(folder)
    assert real.returncode == 0, real.stdout[-3000:] + real.stderr[-3000:]
    for path in (enc1 / "per_object.csv.gz", enc2 / "notebook.ipynb", baselines, figure, results / "enc_depth.csv",
                 results / "tables.md"):
        assert outputs.file_problem(path) is None, path  # whole again
    assert gzip.decompress((enc1 / "per_object.csv.gz").read_bytes()) == gzip.decompress(per_object)
    assert list((results / "enc_depth" / ".replaced").glob("enc1-seed0.*/per_object.csv.gz"))  # kept, not deleted
    assert "Nothing to be done" in (again := _sweep(folder)).stdout + again.stderr  # and now it is done


def test_a_damaged_model_is_moved_aside_and_said_so_truthfully(folder):
    results = folder / "results"
    metrics = json.loads((results / "enc_depth" / "enc1-seed0" / "metrics.json").read_text())
    cache = folder / "models" / metrics["model"]["key"]
    data = bytearray((cache / "model.pt").read_bytes())
    middle = len(data) // 2
    data[middle:middle + 64] = bytes(b ^ 0xFF for b in data[middle:middle + 64])  # inside a tensor: the zip still opens
    (cache / "model.pt").write_bytes(bytes(data))
    assert "does not match the checksum" in outputs.model_problem(cache, metrics["model"]["key"])
    proc = _sweep(folder)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    line = next(ln for ln in proc.stderr.splitlines() if str(cache) in ln)
    assert "does not match the checksum" in line and "made again when a run needs it (none does now)" in line
    assert not cache.exists() and list((folder / "models" / ".replaced").glob(f"{cache.name}.*/model.pt"))


def test_a_table_edited_by_hand_is_kept_not_overwritten(folder):
    results = folder / "results"
    table = results / "enc_depth.md"
    edited = table.read_text() + "\nMy own note on these numbers.\n"
    table.write_text(edited)
    proc = subprocess.run([sys.executable, "-m", "lego", "collect", "--results", str(results), "--experiment",
                           str(folder / "depth.yaml")], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "edited by hand" in proc.stdout and "My own note" not in table.read_text()
    kept = list((results / ".replaced").glob("enc_depth.md.*"))
    assert [k.read_text() for k in kept] == [edited]
    again = subprocess.run([sys.executable, "-m", "lego", "collect", "--results", str(results), "--experiment",
                            str(folder / "depth.yaml")], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0 and "edited by hand" not in again.stdout  # its own tables are not "edits"
