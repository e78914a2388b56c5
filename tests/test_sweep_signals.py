"""The sweep under Ctrl-C and SIGKILL, with real processes and real signals (short, bounded).

A stand-in weight_sharing notebook counts its executions, leaves a child process behind (as the
F-score worker processes of a real evaluation would be) and sleeps; the tests check that Ctrl-C stops
the sweep, its papermill child, the kernel and that grandchild within seconds and records the run as
interrupted, and that a run whose sweep was SIGKILLed is never executed twice at the same time.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import psutil
import pytest

from cli_helpers import sigint_as_default
from data_fixtures import write_fake_ablation_notebook

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="POSIX signals and /proc")

WORK = textwrap.dedent('''
    import json, os, subprocess, sys, time
    from lego import ablations, atomic, fingerprint
    counter = os.path.join(MODEL_CACHE, "executions.txt")
    with open(counter, "a") as f:
        f.write(RUN_DIR + "\\n")
    worker = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])  # like an F-score worker
    with open(os.path.join(MODEL_CACHE, "worker.pid"), "w") as f:
        f.write(str(worker.pid))
    time.sleep(float(os.environ.get("FAKE_SECONDS", "60")))
    RUN = ablations.describe_run("weight_sharing", PRESET=PRESET, DATA_DIR=DATA_DIR, SEED=SEED,
                                 EVAL_VIEWS=EVAL_VIEWS, MAX_STEPS=MAX_STEPS, SHARE_LAYERS=SHARE_LAYERS)
    CFG = ablations.ablation_config("weight_sharing", PRESET, SHARE_LAYERS, seed=SEED, max_steps=MAX_STEPS)
    atomic.write_json(os.path.join(RUN_DIR, "metrics.json"),
                      {**RUN, "overall": {}, "model": {"key": fingerprint.model_key(CFG, DATA_DIR)}})
''')

DRIVER = textwrap.dedent('''
    import sys
    from lego import sweep
    data, results, models, notebooks = sys.argv[1:5]
    runs = sweep.plan("tiny", data, results, only=["weight_sharing"], model_cache=models)[:1]
    print("SWEEP", sweep.run_sweep(runs, notebook_dir=notebooks, progress=False), flush=True)
''')


@pytest.fixture()
def setup(tmp_path):
    data = tmp_path / "data"
    data.mkdir()
    (data / "ShapeNet.json").write_text(json.dumps([{"taxonomy_id": "03001627", "train": ["a"], "test": ["b"]}]))
    notebooks = write_fake_ablation_notebook(tmp_path / "notebooks", WORK)
    models = tmp_path / "models"
    models.mkdir()
    started: list[subprocess.Popen] = []

    def start(seconds: float = 60) -> subprocess.Popen:
        env = {**os.environ, "FAKE_SECONDS": str(seconds)}
        proc = subprocess.Popen([sys.executable, "-c", DRIVER, str(data), str(tmp_path / "results"), str(models),
                                 str(notebooks)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                env=env, start_new_session=True, preexec_fn=sigint_as_default)
        started.append(proc)
        return proc

    yield {"start": start, "models": models, "results": tmp_path / "results"}
    for proc in started:  # nothing this test started may outlive it
        try:
            family = [psutil.Process(proc.pid), *psutil.Process(proc.pid).children(recursive=True)]
        except psutil.NoSuchProcess:
            family = []
        for p in family:
            p.kill()
        proc.wait(timeout=10)
    pid_file = models / "worker.pid"
    if pid_file.is_file():
        with_suppressed_kill(int(pid_file.read_text()))
    for p in psutil.process_iter(["cmdline"]):  # papermill children orphaned by a SIGKILL test
        if str(tmp_path) in " ".join(p.info["cmdline"] or []):
            with_suppressed_kill(p.pid)


def with_suppressed_kill(pid: int) -> None:
    try:
        psutil.Process(pid).kill()
    except psutil.NoSuchProcess:
        pass


def wait_for(predicate, timeout: float, what: str) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return
        time.sleep(0.2)
    raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")


def run_dir(results: Path) -> Path:
    return next((results / "weight_sharing").iterdir())


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["ctrl-c", "sigterm"])
def test_ctrl_c_stops_the_sweep_its_kernel_and_their_workers(setup, sig):
    proc = setup["start"]()
    worker_pid = setup["models"] / "worker.pid"
    wait_for(worker_pid.is_file, 60, "the notebook to start its worker process")
    worker = psutil.Process(int(worker_pid.read_text()))
    t0 = time.monotonic()
    proc.send_signal(sig)
    proc.wait(timeout=20)
    assert time.monotonic() - t0 < 15
    wait_for(lambda: not worker.is_running() or worker.status() == psutil.STATUS_ZOMBIE, 10, "the worker to end")
    status = json.loads((run_dir(setup["results"]) / "status.json").read_text())
    assert status["status"] == "interrupted"


def test_a_run_owned_by_a_killed_sweeps_child_is_not_started_twice(setup):
    first = setup["start"](seconds=6)
    counter = setup["models"] / "executions.txt"
    wait_for(counter.is_file, 60, "the first sweep's notebook to start")
    first.send_signal(signal.SIGKILL)  # its papermill child and kernel go on, owning the run folder
    first.wait(timeout=10)
    second = setup["start"](seconds=6)
    out, _ = second.communicate(timeout=90)
    assert second.returncode == 0, out
    assert len(counter.read_text().splitlines()) == 1  # executed once, by the orphaned child
    assert "'ok': 1" in out and (run_dir(setup["results"]) / "metrics.json").is_file()
