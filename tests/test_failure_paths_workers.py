"""Nothing orphaned (issue 25, item 4): the F-score pool's workers (and `data synth`'s) die with their parent, so
killing `eval` (SIGTERM, SIGKILL) leaves no process behind holding its stdout, and they ignore Ctrl-C, so a
terminal's SIGINT to the whole process group gives no worker tracebacks. Real processes, real signals, bounded.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest
from cli_helpers import sigint_as_default

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG and /proc are Linux's")

# a stand-in for `eval`: scores a batch (which forks the F-score pool), prints the workers' pids, then waits
DRIVER = textwrap.dedent("""
    import sys, time
    import numpy as np
    from lego.compute import metrics
    grids = np.zeros((4, 8, 8, 8), bool)
    grids[:, 2:5, 2:5, 2:5] = True
    metrics.fscore(grids, grids)
    print(" ".join(str(p) for p in metrics._POOL._processes), flush=True)
    time.sleep(120)
""")


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/status") as f:
            return "State:\tZ" not in f.read()  # a zombie has ended, it only awaits its reaping
    except FileNotFoundError:
        return False


def _ignores(pid: int, signum: int) -> bool:
    with open(f"/proc/{pid}/status") as f:
        mask = next(line.split()[1] for line in f if line.startswith("SigIgn:"))
    return bool(int(mask, 16) >> (signum - 1) & 1)


@pytest.fixture()
def driver():
    if len(os.sched_getaffinity(0)) < 2:
        pytest.skip("one core: the F-score runs in the calling process, no pool")
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    # its own process group with SIGINT at its default, like a job in a terminal (a test run started in the
    # background by a script inherits SIGINT ignored, and the Ctrl-C test would then wait for nothing)
    proc = subprocess.Popen([sys.executable, "-c", DRIVER], stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env,
                            start_new_session=True, preexec_fn=sigint_as_default)
    workers: list[int] = []
    try:
        line = proc.stdout.readline().decode()
        workers = [int(p) for p in line.split()]
        assert workers and all(_alive(p) for p in workers), (line, proc.stderr.read() if proc.poll() else "")
        yield proc, workers
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=30)
        for pid in workers:  # never leave one behind, whatever the test found
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)


def _gone_within(pids, seconds: float) -> bool:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if not any(_alive(p) for p in pids):
            return True
        time.sleep(0.1)
    return False


@pytest.mark.parametrize("signum", [signal.SIGKILL, signal.SIGTERM])
def test_pool_workers_die_with_their_parent(driver, signum):
    proc, workers = driver
    assert all(_ignores(p, signal.SIGINT) for p in workers)  # Ctrl-C is the parent's to handle
    os.kill(proc.pid, signum)
    proc.wait(timeout=30)
    assert _gone_within(workers, 10), [p for p in workers if _alive(p)]
    # nobody holds the pipe any more: `eval ... | cat` ends
    assert proc.stdout.read() == b""


def test_ctrl_c_to_the_group_prints_no_worker_traceback(driver):
    proc, workers = driver
    os.killpg(proc.pid, signal.SIGINT)  # what a terminal does on Ctrl-C
    proc.wait(timeout=30)
    assert _gone_within(workers, 10)
    err = proc.stderr.read().decode()
    assert err.count("KeyboardInterrupt") <= 1, err  # the parent's own, from its sleep; none from a worker


def test_synth_workers_die_with_their_parent(tmp_path):
    """`data synth` forks a pool too: SIGKILL it midway, and its workers end."""
    if len(os.sched_getaffinity(0)) < 2:
        pytest.skip("one core: synth runs in one process")
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "lego", "data", "synth", "--out", str(tmp_path / "d"),
                             "--objects-per-category", "20", "--workers", "2"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    workers: list[int] = []
    try:
        deadline = time.monotonic() + 60
        while len(workers) < 2 and time.monotonic() < deadline:
            children = subprocess.run(["ps", "-o", "pid=", "--ppid", str(proc.pid)], capture_output=True, text=True)
            workers = [int(p) for p in children.stdout.split()]
            time.sleep(0.1)
        assert len(workers) >= 2, "synth started no pool"
        proc.kill()
        proc.wait(timeout=30)
        assert _gone_within(workers, 10), [p for p in workers if _alive(p)]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=30)
        for pid in workers:
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)
