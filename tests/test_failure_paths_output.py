"""Output a log file can hold (issue 25, item 8): where stderr is not a terminal, progress is a line every few
percent (no bar redrawn with carriage returns), and `train` prints no model-summary table and no `srun` hint.
"""

from __future__ import annotations

import io
import os
import subprocess
import sys

from lego.base.progress import Lines


def _run(*argv: str, cwd) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.run([sys.executable, "-m", "lego", *argv], capture_output=True, text=True, timeout=300,
                          env=env, cwd=cwd)


def test_lines_print_one_line_per_ten_percent():
    out = io.StringIO()
    with Lines(total=1000, desc="work", unit="obj", file=out) as lines:
        for _ in range(1000):
            lines.update()
    text = out.getvalue().splitlines()
    assert len(text) == 10 and text[0].startswith("work: 10% (100/1000 obj") and text[-1].startswith("work: 100%")
    resumed = io.StringIO()
    more = Lines(total=10, desc="train", unit="steps", initial=5, file=resumed)
    more.update(5)
    assert resumed.getvalue().startswith("train: 100% (10/10 steps")


def test_synth_into_a_log_file(tmp_path):
    synth = _run("data", "synth", "--out", "D", "--objects-per-category", "1", "--workers", "1", cwd=tmp_path)
    assert synth.returncode == 0, synth.stderr[-2000:]
    assert "\r" not in synth.stderr
    progress = [line for line in synth.stderr.splitlines() if line.startswith("synth: ")]
    assert 1 <= len(progress) <= 11 and progress[-1].startswith("synth: 100% (13/13 obj"), synth.stderr
    assert len(synth.stderr.splitlines()) == len(progress)


def test_train_into_a_log_file(data, tmp_path):
    train = _run("train", "--preset", "tiny", "--data", str(data), "--out", "R", "--set", "accelerator=cpu",
                 "--set", "max_steps=10", cwd=tmp_path)
    assert train.returncode == 0, train.stderr[-2000:]
    err = train.stderr
    assert "\r" not in err and "srun" not in err and "| Name" not in err and "Trainable params" not in err, err
    lines = err.splitlines()
    assert lines and all(line.startswith("train: ") for line in lines), err
    assert lines[-1].startswith("train: 100% (10/10 steps")
    no_progress = _run("train", "--preset", "tiny", "--data", str(data), "--out", "R", "--set", "accelerator=cpu",
                       "--set", "max_steps=11", "--resume", "--no-progress", cwd=tmp_path)
    assert no_progress.returncode == 0 and no_progress.stderr == "", no_progress.stderr
