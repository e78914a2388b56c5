"""lego.base.processes (issue 34, item 6): a job watches only the sweep that started it, and the guard ends what
its command leaves behind (orphans included), when the command ends or when the guard's parent dies."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

from lego.base import processes

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="prctl and /proc")

# a command that leaves an orphan behind: its child starts a sleeper in a session of its own and exits at once
ORPHANING = ("import subprocess, sys; p = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(120)'], "
             "start_new_session=True); open(sys.argv[1], 'w').write(str(p.pid))")


def _gone(pid: int, timeout: float = 20) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            if psutil.Process(pid).status() == psutil.STATUS_ZOMBIE:
                return True
        except psutil.NoSuchProcess:
            return True
        time.sleep(0.1)
    return False


def test_a_job_watches_only_the_front_among_its_ancestors():
    parent = psutil.Process(os.getppid())
    assert processes.sweep_ancestors(f"{parent.pid}:{parent.create_time()!r}") == [parent]
    assert processes.sweep_ancestors(f"{parent.pid}:{parent.create_time() + 5!r}") is None  # a reused pid
    assert processes.sweep_ancestors(f"{os.getpid()}:{psutil.Process().create_time()!r}") is None  # not an ancestor
    assert processes.sweep_ancestors("") is None and processes.sweep_ancestors("garbage") is None


def test_the_guard_ends_what_its_command_left_behind(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    pid_file = tmp_path / "orphan.pid"
    done = subprocess.run(processes.guarded([sys.executable, "-c", ORPHANING, str(pid_file)]), env=env, timeout=60)
    assert done.returncode == 0
    assert _gone(int(pid_file.read_text())), "the orphan outlived the guard"


def test_the_guard_ends_everything_under_it_when_its_parent_dies(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    pid_file = tmp_path / "sleeper.pid"
    sleeper = ("import subprocess, sys, time; p = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(120)']);"
               " open(sys.argv[1], 'w').write(str(p.pid)); time.sleep(120)")
    # a parent that starts the guard and waits: SIGKILL it, as a job killed while papermill runs
    parent = subprocess.Popen([sys.executable, "-c", "import subprocess, sys; subprocess.run(sys.argv[1:])",
                               *processes.guarded([sys.executable, "-c", sleeper, str(pid_file)])], env=env)
    try:
        end = time.monotonic() + 30
        while not pid_file.is_file() or not pid_file.read_text():
            assert time.monotonic() < end, "the guarded command did not start"
            time.sleep(0.1)
        grandchild = int(pid_file.read_text())
        parent.send_signal(signal.SIGKILL)
        parent.wait(timeout=10)
        assert _gone(grandchild), "a process under the guard outlived the guard's parent"
    finally:
        if parent.poll() is None:
            parent.kill()


def test_a_job_that_starts_after_its_sweep_is_gone_stops_at_once():
    """A job still importing when its sweep was SIGKILLed never sees the front among its ancestors: it stops (the
    race that left a second report job running); a SLURM job, whose front is never an ancestor, does not."""
    code = "from lego.base import processes; processes.stop_with_sweep(); import time; time.sleep(30)"
    gone = {**os.environ, processes.FRONT_ENV: "999999999:1.0"}
    gone.pop("SLURM_JOB_ID", None)
    local = subprocess.run([sys.executable, "-c", code], env=gone, capture_output=True, text=True, timeout=60)
    assert local.returncode == -signal.SIGTERM and "stops too" in local.stderr
    on_a_node = subprocess.run([sys.executable, "-c", code.replace("30", "0.1")], env={**gone, "SLURM_JOB_ID": "7"},
                               capture_output=True, text=True, timeout=60)
    assert on_a_node.returncode == 0
