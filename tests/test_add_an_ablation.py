"""A new ablation is one entry of the experiment file: the decoder-depth ablation of docs/add-an-ablation.md, added
by a config file alone (nothing under lego/ edited), runs through the workflow on the tiny preset to its table and
generated discussion."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from data_fixtures import make_r2n2_dataset

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="Snakemake's local executor, /proc")

ROOT = Path(__file__).resolve().parents[1]
ENTRY = textwrap.dedent("""
    ablations:
      decoder_depth:
        title: Decoder depth
        notebook: notebooks/ablations/ablation.ipynb   # the generic report: no notebook of its own
        param: N_DEC_LAYERS
        field: n_dec_layers
        values: [1, 2]
        setting: "dec{value}"
        label: "{value} decoder layers"
        reference: 1
""")


def test_an_ablation_added_by_a_config_entry_alone_runs_to_its_table(tmp_path):
    data = make_r2n2_dataset(tmp_path / "boxes")
    experiment = tmp_path / "decoder_depth.yaml"
    experiment.write_text(ENTRY)
    results, models = tmp_path / "results", tmp_path / "runs" / "models"
    before = subprocess.run(["git", "status", "--porcelain", "lego"], cwd=ROOT, capture_output=True, text=True).stdout
    proc = subprocess.run(
        [sys.executable, "-m", "lego", "sweep", "--experiment", str(experiment), "--only", "decoder_depth",
         "--preset", "tiny", "--data", str(data), "--results", str(results), "--models", str(models),
         "--stems", str(tmp_path / "runs" / "stems"), "--max-steps", "3", "--eval-views", "1,2", "--cores", "2"],
        cwd=ROOT, capture_output=True, text=True, timeout=600, env={**__import__("os").environ, "OMP_NUM_THREADS": "1"})
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert subprocess.run(["git", "status", "--porcelain", "lego"], cwd=ROOT, capture_output=True,
                          text=True).stdout == before  # nothing under lego/ was touched

    runs = {p.parent.name: json.loads(p.read_text()) for p in (results / "decoder_depth").glob("*/metrics.json")}
    assert set(runs) == {"dec1-seed0", "dec2-seed0"}
    assert {r["config"]["n_dec_layers"] for r in runs.values()} == {1, 2}  # each arm trained its own depth
    assert runs["dec1-seed0"]["model"]["key"] != runs["dec2-seed0"]["model"]["key"]
    table = (results / "decoder_depth.md").read_text()
    assert table.startswith("## Decoder depth")
    assert "1 decoder layers" in table and "2 decoder layers" in table
    iou = runs["dec2-seed0"]["overall"]["2"]["iou"]
    assert f"{iou:.3f}" in table  # the table is made from the run's metrics
    assert "## Decoder depth" in (results / "tables.md").read_text()
    assert (results / "figures" / "decoder_depth.png").is_file()
