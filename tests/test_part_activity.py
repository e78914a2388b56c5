"""scripts/part_activity.py: its block coverage is the evaluation's, its part counts lie in [0, q]."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "part_activity.py"
DATA_OBJECTS = (1, 2, 1)


def test_reports_the_evaluations_block_coverage(data, ckpt):
    from lego.engine.checkpoint import load_model
    from lego.engine.evaluate import evaluate

    out = subprocess.run([sys.executable, str(SCRIPT), "--ckpt", str(ckpt), "--data", str(data), "--split", "val",
                          "--views", "2"], capture_output=True, text=True, check=True).stdout
    model, cfg = load_model(ckpt)
    expected = evaluate(model, cfg, data, [2], split="val", with_fscore=False)["overall"]["2"]["block_coverage"]
    last = out.strip().splitlines()[-1]
    visible, total, cov = re.fullmatch(r"visible parts per object: ([\d.]+) of (\d+); block coverage ([\d.na]+)",
                                       last).groups()
    assert int(total) == cfg.n_queries
    assert 0 <= float(visible) <= cfg.n_queries
    assert 0 < expected < 1 and float(cov) == pytest.approx(expected, abs=5e-4)  # a share, not a trivial 0 or 1
    rows = [line.split() for line in out.splitlines() if re.match(r"\s*\d+\s", line)]
    assert [int(r[0]) for r in rows] == list(range(cfg.n_queries))
    assert all(0 <= float(r[1]) <= 1 for r in rows)


def test_a_missing_checkpoint_is_one_line_and_exit_1(data, tmp_path):
    missing = tmp_path / "none.pt"
    proc = subprocess.run([sys.executable, str(SCRIPT), "--ckpt", str(missing), "--data", str(data)],
                          capture_output=True, text=True)
    assert proc.returncode == 1 and proc.stdout == ""
    assert proc.stderr.count("\n") == 1 and str(missing) in proc.stderr and "Traceback" not in proc.stderr
