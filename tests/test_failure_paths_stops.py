"""Every stop honest (issue 25, item 3): SIGTERM (kill, SLURM's time limit, preemption, scancel) and SIGINT stop
`train` after the current batch with a non-zero exit status (143, 130), one line naming the step, the last
checkpoint and the resume command, and no finished run left behind; `lego.engine.train.fit` raises `Interrupted`,
so a caller (`lego.jobs.model_cache.train_or_load`) never takes a stopped run for a finished one.

The subprocess test sends a real SIGTERM to a real `python -m lego train`; the others send signals to this
process from inside a training step, so they are fast. Every process a test starts is ended in a `finally`.
"""

from __future__ import annotations

import os
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from cli_helpers import assert_one_line, run

from lego.base.errors import Interrupted
from lego.base.presets import resolve
from lego.engine.lit import LitLegoFormer
from lego.engine.train import fit

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="POSIX signals")

CPU = ["--set", "accelerator=cpu", "--no-progress"]
KW = dict(preset="tiny", progress=False, model_summary=False)


def _signal_at_step(monkeypatch, step: int, *signums: int) -> None:
    """Training step `step` sends `signums` to this process (then computes its loss as usual)."""
    original = LitLegoFormer.training_step

    def training_step(self, batch, batch_idx):
        if self.global_step == step:
            for signum in signums:
                os.kill(os.getpid(), signum)
        return original(self, batch, batch_idx)

    monkeypatch.setattr(LitLegoFormer, "training_step", training_step)


@pytest.fixture()
def sigint_as_terminal():
    """A terminal's Ctrl-C in this process, even when the tests were started with SIGINT ignored."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def test_sigterm_makes_fit_raise_and_writes_no_finished_model(monkeypatch, data, tmp_path):
    before = signal.getsignal(signal.SIGTERM)
    _signal_at_step(monkeypatch, 3, signal.SIGTERM)
    out = tmp_path / "run"
    cfg = resolve("tiny", ["accelerator=cpu", "max_steps=50", "val_every_steps=2"])
    with pytest.raises(Interrupted) as stop:
        fit(cfg, data, out, **KW)
    err = stop.value
    assert err.exit_code == 143 and err.signum == signal.SIGTERM
    assert err.step == 4  # the batch that got the signal is finished, then training stops
    assert err.checkpoint == out / "checkpoints" / "last.ckpt" and err.checkpoint_step == 4
    assert "interrupted by SIGTERM at step 4" in str(err) and str(err.checkpoint) in str(err)
    model = torch.load(out / "model.pt", weights_only=True)
    assert model["global_step"] == 4 and not model.get("finished")  # the checkpoint's export, not a finished run
    assert signal.getsignal(signal.SIGTERM) is before  # fit put the previous handler back
    # and it resumes from there to the end, which is then a finished run
    path = fit(resolve("tiny", ["accelerator=cpu", "max_steps=6", "val_every_steps=2"]), data, out, resume=True, **KW)
    finished = torch.load(path, weights_only=True)
    assert finished["global_step"] == 6 and finished["finished"] is True


def test_train_or_load_records_no_cache_entry_for_a_stopped_training(monkeypatch, data, tmp_path):
    from lego.jobs import model_cache

    _signal_at_step(monkeypatch, 1, signal.SIGTERM)
    cfg = resolve("tiny", ["accelerator=cpu", "max_steps=50", "val_every_steps=100"])
    with pytest.raises(Interrupted) as stop:
        model_cache.train_or_load(cfg, data, tmp_path / "models", preset="tiny")
    assert stop.value.exit_code == 143 and stop.value.checkpoint is None
    assert not list((tmp_path / "models").rglob("cache.json"))
    assert model_cache.cached_model_path(cfg, data, tmp_path / "models") is None


def test_sigint_before_the_first_checkpoint(capsys, monkeypatch, data, tmp_path, sigint_as_terminal):
    """Ctrl-C at the first step, before any checkpoint exists: exit 130 and the command that starts again."""
    _signal_at_step(monkeypatch, 0, signal.SIGINT)
    handler = signal.getsignal(signal.SIGINT)
    out = tmp_path / "run"
    code, err, _ = run(capsys, "train", "--preset", "tiny", *CPU, "--set", "val_every_steps=1000", "--data", data,
                       "--out", out)
    assert code == 130, err
    assert_one_line(err, "interrupted by SIGINT at step 1, before the first checkpoint", "nothing to resume",
                    f"--out {out}")
    assert err[0].endswith("--overwrite")
    assert not (out / "checkpoints" / "last.ckpt").exists() and not (out / "model.pt").exists()
    assert signal.getsignal(signal.SIGINT) is handler  # the previous handler is back


def test_a_second_signal_stops_at_once(monkeypatch, data, tmp_path, sigint_as_terminal):
    """Two Ctrl-C in one step: the second one does not wait for the end of the batch."""
    seen = []
    original = LitLegoFormer.training_step

    def training_step(self, batch, batch_idx):
        if self.global_step == 2:
            os.kill(os.getpid(), signal.SIGINT)
            os.kill(os.getpid(), signal.SIGINT)  # KeyboardInterrupt here, inside the step
            seen.append("not stopped")
        return original(self, batch, batch_idx)

    monkeypatch.setattr(LitLegoFormer, "training_step", training_step)
    with pytest.raises(Interrupted) as stop:
        fit(resolve("tiny", ["accelerator=cpu", "max_steps=50", "val_every_steps=100"]), data, tmp_path / "r", **KW)
    assert stop.value.exit_code == 130 and stop.value.step == 2 and seen == []


def test_ignored_sigint_stays_ignored(monkeypatch, data, tmp_path):
    """A train started with Ctrl-C ignored (nohup, `cmd &` in a script) keeps ignoring it; SIGTERM still stops it."""
    seen = []
    original = LitLegoFormer.training_step

    def training_step(self, batch, batch_idx):
        seen.append(signal.getsignal(signal.SIGINT))
        return original(self, batch, batch_idx)

    monkeypatch.setattr(LitLegoFormer, "training_step", training_step)
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        fit(resolve("tiny", ["accelerator=cpu", "max_steps=1"]), data, tmp_path / "r", **KW)
    finally:
        signal.signal(signal.SIGINT, previous)
    assert seen == [signal.SIG_IGN]


def test_sigterm_of_a_real_train_process(data, tmp_path):
    """`kill PID` of `python -m lego train`: exit 143, one line (step, checkpoint, resume command), and the
    printed command resumes."""
    out = tmp_path / "run"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    argv = [sys.executable, "-m", "lego", "train", "--preset", "tiny", *CPU, "--set", "max_steps=100000",
            "--set", "val_every_steps=2", "--data", str(data), "--out", str(out)]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        deadline = time.monotonic() + 120
        while not (out / "checkpoints" / "last.ckpt").exists():
            assert proc.poll() is None, proc.communicate()[1][-2000:]
            assert time.monotonic() < deadline, "no checkpoint within 120 s"
            time.sleep(0.2)
        time.sleep(0.5)
        proc.send_signal(signal.SIGTERM)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate(timeout=30)
    err = [line for line in stderr.splitlines() if line.strip()]
    assert proc.returncode == 143, stderr[-2000:]
    assert stdout == ""  # no summary line: nothing finished
    last = err[-1]
    assert last.startswith("python -m lego train: error: interrupted by SIGTERM at step "), err
    assert f"the last checkpoint is {out / 'checkpoints' / 'last.ckpt'} (step " in last
    assert "Traceback" not in stderr and "Received SIGTERM" not in stderr
    step = int(last.split("(step ", 1)[1].split(")")[0])
    model = torch.load(out / "model.pt", weights_only=True)
    assert model["global_step"] == step and not model.get("finished")
    command = shlex.split(last.split("resume with: ", 1)[1])
    assert command[:4] == ["python", "-m", "lego", "train"] and command[-1] == "--resume"
    resumed = subprocess.run([sys.executable, *command[1:-1], "--set", f"max_steps={step + 1}", "--resume"],
                             capture_output=True, text=True, timeout=180, env=env)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    done = torch.load(Path(out) / "model.pt", weights_only=True)
    assert done["global_step"] == step + 1 and done["finished"] is True


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["sigint", "sigterm"])
def test_a_job_stopped_during_its_imports_logs_one_line(signum):
    """Issue 42, item 3: a job stopped while its modules loaded left a 100-line KeyboardInterrupt traceback in its log
    (SIGINT; SIGTERM left nothing at all). The signal is sent once the process is inside the command modules' imports
    (`-X importtime` reports each import as it ends; `lego.base.presets` is first imported by `info`'s register):
    one line saying so, and 128 + the signal."""
    from cli_helpers import sigint_as_default

    argv = [sys.executable, "-X", "importtime", "-m", "lego", "job", "model", "no-such-key", "--preset", "tiny"]
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            preexec_fn=sigint_as_default)
    try:
        lines = []
        for line in proc.stderr:
            if line.startswith("import time:"):
                if line.rstrip().endswith("| lego.base.presets"):  # first imported by the first command module's
                    proc.send_signal(signum)  # register(): inside build_parser, the whole sweep and job stack to go
                continue
            lines.append(line.rstrip())
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    lines = [line for line in lines if line.strip()]
    assert proc.returncode == 128 + signum, lines
    assert len(lines) == 1 and f"stopped by signal {signum}" in lines[0], lines
    assert "Traceback" not in lines[0]


def test_a_sweep_removes_the_snakemake_locks_a_killed_sweep_of_its_folder_left(tmp_path, monkeypatch, capsys):
    """A SIGKILL of Snakemake leaves its lock files (.snakemake/locks/N.output.lock, each naming the files it locked).
    The next sweep of the folder, holding the folder's own lock (so no sweep of it is alive), removes those that
    name a file in it, and only those. Here in a locks folder of the test's own: the checkout's is shared with every
    Snakemake that runs in it, and each one that ends removes the whole folder."""
    from lego.commands import sweep_lock

    locks = tmp_path / "engine-locks"
    locks.mkdir()
    monkeypatch.setattr(sweep_lock, "ENGINE_LOCKS", locks)  # an absolute path: project_root() / it is itself
    monkeypatch.setattr(sweep_lock, "LOCKS", tmp_path / "lego-locks")
    results, other = tmp_path / "results", tmp_path / "other"
    (locks / "0.output.lock").write_text(f"{results}/weight_sharing/vanilla-seed0/metrics.json\n{results}/tables.md\n")
    (locks / "1.output.lock").write_text(f"{other}/tables.md\n")  # another folder's sweep: not ours to remove
    handle = sweep_lock.take(results)
    try:
        out = capsys.readouterr().out
        assert not (locks / "0.output.lock").exists() and (locks / "1.output.lock").exists()
        assert "removed" in out and "0.output.lock" in out and "a lock that a stopped sweep of this folder left" in out
        from lego.base.errors import Busy

        with pytest.raises(Busy):
            sweep_lock.take(results)  # a second sweep of the folder meanwhile: refused, nothing removed
    finally:
        handle.close()
