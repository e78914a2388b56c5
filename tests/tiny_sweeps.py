"""A researcher's own ablation swept on the tiny preset through the workflow (shared by test_own_experiment and
test_damaged_outputs): the entry, the sweep command, and Snakemake's count of the jobs it planned or ran."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ENC_DEPTH = """
ablations:
  enc_depth:
    title: Encoder depth
    notebook: notebooks/ablations/ablation.ipynb
    param: N_ENC_LAYERS
    field: n_enc_layers
    values: [1, 2]
    setting: "enc{value}"
    label: "{value} encoder layers"
"""


def sweep(folder: Path, results: str | Path, *extra: str, cwd: Path = ROOT) -> subprocess.CompletedProcess:
    """`lego sweep` of folder/depth.yaml's enc_depth on folder/boxes into `results`, over folder/models, 3 steps."""
    return subprocess.run(
        [sys.executable, "-m", "lego", "sweep", "--experiment", str(folder / "depth.yaml"), "--only", "enc_depth",
         "--preset", "tiny", "--data", str(folder / "boxes"), "--results", str(results),
         "--models", str(folder / "models"), "--stems", str(folder / "stems"), "--max-steps", "3",
         "--eval-views", "1", "--cores", "2", *extra],
        cwd=cwd, capture_output=True, text=True, timeout=600, env={**os.environ, "OMP_NUM_THREADS": "1"})


def snakemake_jobs(text: str) -> dict[str, int]:
    """Snakemake's "Job stats" table: {rule: count} of the jobs it planned (a dry run) or ran."""
    lines = text.splitlines()
    if "Job stats:" not in lines:
        return {}
    counts = {}
    for line in lines[lines.index("Job stats:") + 3:]:
        parts = line.split()
        if len(parts) != 2 or parts[0] == "total":
            break
        counts[parts[0]] = int(parts[1])
    return counts
