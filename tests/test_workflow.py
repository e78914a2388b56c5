"""The workflow under Ctrl-C, SIGTERM and a failing job, with real processes and real signals (short, bounded).

`python -m lego sweep` runs Snakemake on a small generated dataset (tiny preset, 2 training steps);
a stand-in weight_sharing notebook counts its executions, leaves a child process behind (as the
F-score workers of a real evaluation would be) and sleeps. The tests check that a stop ends the sweep,
Snakemake, the report job, its kernel and that grandchild within seconds, that nothing counts as done
afterwards, that the next invocation re-runs exactly the stopped job, and that a failing report is
recorded while the other runs finish.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from base64 import urlsafe_b64encode
from pathlib import Path

import psutil
import pytest
from cli_helpers import sigint_as_default
from data_fixtures import make_r2n2_dataset, write_fake_ablation_notebook

from lego.base.paths import project_root
from lego.commands import sweep_lock

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="POSIX signals and /proc")

WORK = textwrap.dedent('''
    import json, os, subprocess, sys, time
    from lego.base import atomic
    from lego.data import list_objects
    from lego.experiments import measure
    from lego.compute import fingerprint
    from lego.experiments import plan
    counter = os.path.join(MODEL_CACHE, "executions.txt")
    with open(counter, "a") as f:
        f.write(RUN_DIR + "\\n")
    if SHARE_LAYERS and os.environ.get("FAKE_FAIL_SHARED"):
        raise ValueError("deliberate failure for the test")
    worker = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])  # like an F-score worker
    with open(os.path.join(MODEL_CACHE, "worker.pid"), "w") as f:
        f.write(str(worker.pid))
    time.sleep(float(os.environ.get("FAKE_SECONDS", "60")))
    RUN = plan.run_identity("weight_sharing", PRESET=PRESET, DATA_DIR=DATA_DIR, SEED=SEED,
                            EVAL_VIEWS=EVAL_VIEWS, MAX_STEPS=MAX_STEPS, SHARE_LAYERS=SHARE_LAYERS)
    CFG = plan.ablation_config("weight_sharing", PRESET, SHARE_LAYERS, seed=SEED, max_steps=MAX_STEPS)
    atomic.write_json(os.path.join(RUN_DIR, "config.json"), {})  # what a finished report leaves beside its metrics
    TEST = list_objects(DATA_DIR, "test")  # a per-object row of each test object, as an evaluation writes them
    atomic.write_bytes(os.path.join(RUN_DIR, "per_object.csv.gz"), measure.per_object_csv(
        [{"taxonomy_id": o.taxonomy_id, "model_id": o.model_id, "category": o.category, "iou": {"1": 0.5}} for o in TEST]))
    atomic.write_json(os.path.join(RUN_DIR, "metrics.json"),
                      {**RUN, "overall": {}, "views": [1], "model": {"key": fingerprint.model_key(CFG, DATA_DIR)}})
''')


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    return make_r2n2_dataset(tmp_path_factory.mktemp("data") / "boxes")


@pytest.fixture()
def setup(tmp_path, dataset):
    notebooks = write_fake_ablation_notebook(tmp_path / "notebooks", WORK)
    models = tmp_path / "models"
    started: list[subprocess.Popen] = []

    def start(seconds: float = 60, *, only_first: bool = True, sigint_ignored: bool = False, max_steps: int = 2,
              **env) -> subprocess.Popen:
        env = {**os.environ, "FAKE_SECONDS": str(seconds), "LEGO_ABLATION_NOTEBOOKS": str(notebooks), **env}
        argv = [sys.executable, "-m", "lego", "sweep", "--preset", "tiny", "--data", str(dataset),
                "--results", str(tmp_path / "results"), "--models", str(models), "--stems", str(tmp_path / "stems"),
                "--only", "weight_sharing", "--max-steps", str(max_steps), "--eval-views", "1", "--cores", "2"]
        proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
                                start_new_session=True,
                                preexec_fn=sigint_ignored_fn if sigint_ignored else sigint_as_default)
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
    for p in psutil.process_iter(["cmdline"]):
        if str(tmp_path) in " ".join(p.info["cmdline"] or []):
            p.kill()


def sigint_ignored_fn() -> None:
    """As a non-interactive shell starts `cmd &`: SIGINT ignored (inherited by everything the sweep starts)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def wait_for(predicate, timeout: float, what: str) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return
        time.sleep(0.2)
    raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")


def executions(models: Path) -> list[str]:
    counter = models / "executions.txt"
    return counter.read_text().splitlines() if counter.is_file() else []


@pytest.mark.parametrize("sig, ignored", [(signal.SIGINT, False), (signal.SIGTERM, True)],
                         ids=["ctrl-c", "sigterm-of-a-background-sweep"])
def test_a_stop_ends_the_sweep_its_jobs_kernel_and_workers_and_the_next_run_resumes(setup, sig, ignored):
    proc = setup["start"](sigint_ignored=ignored)  # a sweep started with `&` by a script ignores SIGINT
    worker_pid = setup["models"] / "worker.pid"
    wait_for(worker_pid.is_file, 180, "a report's notebook to start its worker process")
    worker = psutil.Process(int(worker_pid.read_text()))
    family = [psutil.Process(proc.pid), *psutil.Process(proc.pid).children(recursive=True)]
    t0 = time.monotonic()
    proc.send_signal(sig)
    out, _ = proc.communicate(timeout=60)
    assert time.monotonic() - t0 < 30, out
    assert proc.returncode == 128 + sig, out  # a stop is never a success
    wait_for(lambda: not worker.is_running() or worker.status() == psutil.STATUS_ZOMBIE, 15, "the worker to end")
    alive = [p for p in family if p.is_running() and p.status() != psutil.STATUS_ZOMBIE]
    assert not alive, [p.cmdline() for p in alive]  # Snakemake, the job, papermill, the kernel: all gone
    stopped = Path(executions(setup["models"])[0])
    assert not (stopped / "metrics.json").exists()  # nothing half-done counts as done
    # the next invocation runs the stopped report again (and the other one), trains nothing twice
    again = setup["start"](seconds=1)
    out, _ = again.communicate(timeout=300)
    assert again.returncode == 0, out
    runs = executions(setup["models"])
    assert runs.count(str(stopped)) == 2 and len(runs) == 3, (runs, out)
    assert sorted(p.name for p in setup["models"].glob("*/cache.json")) == ["cache.json", "cache.json"]
    assert (setup["results"] / "tables.md").is_file() and (setup["results"] / "RUN_RECORD.md").is_file()
    third = setup["start"](seconds=1)
    out, _ = third.communicate(timeout=120)
    assert third.returncode == 0 and "Nothing to be done" in out, out
    assert len(executions(setup["models"])) == 3


def test_a_stop_that_came_as_a_job_wrote_its_output_resumes_all_the_way(setup):
    """The state a stop leaves when it comes as a model job has just written its cache: Snakemake marks that existing
    file incomplete, and the stopped report's metrics. Snakemake 9.27 then reran the model's job alone and ended with
    status 0 (every rule's inputs are `ancient`): seen under load as a resumed sweep that returned 0 having run no
    report. The workflow's check finds the cache complete and clears the mark, so one invocation resumes it all, and
    the model is not trained again."""
    first = setup["start"](seconds=1)
    out, _ = first.communicate(timeout=300)
    assert first.returncode == 0, out
    models, results = setup["models"], setup["results"]
    shared = next(models.glob("m-lego-q12-tv4-shared-*"))
    for metrics in results.glob("weight_sharing/*/metrics.json"):
        metrics.unlink()
    (results / "tables.md").unlink()
    (models / "executions.txt").unlink()
    markers = project_root() / ".snakemake" / "incomplete"  # Snakemake's own record (its file persistence)
    for output in (shared / "cache.json", results / "weight_sharing" / "vanilla-seed0" / "metrics.json"):
        (markers / urlsafe_b64encode(str(output).encode()).decode()).write_text('{"external_jobid": null}')
    again = setup["start"](seconds=1)
    out, _ = again.communicate(timeout=300)
    assert again.returncode == 0, out
    assert (results / "tables.md").is_file(), out
    assert sorted(Path(p).name for p in executions(models)) == ["shared-seed0", "vanilla-seed0"], out
    assert "Snakemake's mark of it as incomplete" in out and "running it again" not in out
    assert not (markers / urlsafe_b64encode(str(shared / "cache.json").encode()).decode()).exists()
    assert "rule model:" not in out, out  # the complete model is not trained again


def test_a_failing_report_is_recorded_and_the_others_finish(setup):
    proc = setup["start"](seconds=1, FAKE_FAIL_SHARED="1")
    out, _ = proc.communicate(timeout=300)
    assert proc.returncode == 1, out
    failed = [json.loads(p.read_text()) for p in setup["results"].glob("weight_sharing/*/status.json")]
    assert sorted(s["status"] for s in failed) == ["failed", "ok"]
    assert any("deliberate failure for the test" in (s.get("error") or "") for s in failed)
    record = json.loads((setup["results"] / "RUN_RECORD.json").read_text())
    assert (record["runs_ok"], record["runs_failed"]) == (1, 1)
    # fixed: the next invocation runs the failed report only
    again = setup["start"](seconds=1)
    out, _ = again.communicate(timeout=300)
    assert again.returncode == 0, out
    assert len(executions(setup["models"])) == 3


def _named(family: list[psutil.Process], *words: str, kernel_under: bool = False) -> psutil.Process:
    """The process whose arguments hold `words` in a row (with a kernel among its descendants)."""
    for p in family:
        with contextlib.suppress(psutil.Error):
            argv = p.cmdline()
            if any(argv[i:i + len(words)] == list(words) for i in range(len(argv))):
                if not kernel_under or any("ipykernel" in " ".join(c.cmdline()) for c in p.children(recursive=True)):
                    return p
    raise AssertionError(f"no process with {words} in {[p.cmdline() for p in family]}")


@pytest.mark.parametrize("target", ["front", "snakemake", "job"])
def test_a_sigkill_of_any_process_of_the_sweep_ends_what_it_started(setup, target):
    """Issue 34, item 6: SIGKILL runs no handler, yet nothing outlives the process that started it: Snakemake dies
    with the front, the jobs with Snakemake (or the front), papermill with its job and the kernel with papermill,
    within seconds, and nothing counts as done. (A job's own death is a failed job: the sweep goes on.)"""
    proc = setup["start"]()
    worker_pid = setup["models"] / "worker.pid"
    wait_for(worker_pid.is_file, 180, "a report's notebook to start its worker process")
    family = [psutil.Process(proc.pid), *psutil.Process(proc.pid).children(recursive=True)]
    victim = {"front": psutil.Process(proc.pid), "snakemake": _named(family, "-m", "snakemake"),
              "job": _named(family, "-m", "lego", "job", "report", kernel_under=True)}[target]
    under = victim.children(recursive=True)
    assert any("ipykernel" in " ".join(p.cmdline()) for p in under), [p.cmdline() for p in under]
    victim.kill()
    killed_at = time.monotonic()
    if target == "front":
        proc.wait(timeout=10)
    if target == "snakemake":  # issue 42, item 3: the front ends the jobs Snakemake left at once, and says so
        out, _ = proc.communicate(timeout=60)
        said = [line for line in out.splitlines() if f"Snakemake (pid {victim.pid}) was killed by signal 9" in line]
        assert len(said) == 1 and "the jobs it was running were ended" in said[0], out
        assert proc.returncode == 128 + signal.SIGKILL, out
        assert time.monotonic() - killed_at < 20, out
    watched = under if target == "job" else [p for p in family if p.pid != proc.pid]  # the front: the test's child
    try:
        wait_for(lambda: not any(p.is_running() and p.status() != psutil.STATUS_ZOMBIE for p in watched), 30,
                 f"every process under the {target} to end after its SIGKILL")
    except AssertionError:
        alive = [p.cmdline() for p in watched if p.is_running() and p.status() != psutil.STATUS_ZOMBIE]
        raise AssertionError(f"alive after a SIGKILL of the {target}: {alive}") from None
    stopped = Path(executions(setup["models"])[0])
    assert not (stopped / "metrics.json").exists()
    if target == "snakemake":  # its locks stay behind; no sweep of the folder is alive, so the next one goes on
        # The state, not a line: any other Snakemake of this checkout that ends (another test's, at -n 2) removes the
        # whole .snakemake/locks folder, so whether a "removed ... lock" line comes depends on the load (issue 42,
        # item 7); tests/test_failure_paths_stops.py tests the removal itself.
        again = setup["start"](seconds=1)
        out, _ = again.communicate(timeout=300)
        assert again.returncode == 0 and "LockException" not in out, out
        assert not sweep_lock.stale_engine_locks(setup["results"]), out  # none names the folder any more
        assert (setup["results"] / "tables.md").is_file(), out


def test_a_sigkill_of_snakemake_ends_the_training_it_left_at_once(setup):
    """Issue 42, item 3: the model job ran on 5-10 s with parent pid 1 after a SIGKILL of Snakemake, and the front only
    printed its run record. Now the front ends the jobs at once (the training stops after its batch, or, in its
    imports, with one line), says what happened in one line, and exits 137; the job's log holds no traceback."""
    proc = setup["start"](max_steps=10**6)  # a training that would run for hours
    family: list[psutil.Process] = []

    def training() -> psutil.Process | None:
        with contextlib.suppress(psutil.Error):
            family[:] = [psutil.Process(proc.pid), *psutil.Process(proc.pid).children(recursive=True)]
            return next((p for p in family if "model" in p.cmdline() and "job" in p.cmdline()), None)
        return None

    wait_for(training, 180, "a model job to start")
    job = training()
    engine = _named(family, "-m", "snakemake")
    time.sleep(1.0)  # into its imports or its training: either way it must end at once, and say why in one line
    engine.kill()
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signal.SIGKILL, out
    assert sum(f"Snakemake (pid {engine.pid}) was killed by signal 9" in line for line in out.splitlines()) == 1, out
    wait_for(lambda: not job.is_running() or job.status() == psutil.STATUS_ZOMBIE, 5, "the orphaned training to end")
    logs = list((setup["results"] / ".sweep" / "logs").glob("model-*.log"))
    assert logs, out
    for log in logs:  # the job says why it stopped, in one line
        lines = [line for line in log.read_text().splitlines() if line.strip()]
        assert lines and "Traceback" not in "\n".join(lines), (log, lines[-40:])
        assert "stopped by signal 15" in lines[-1] or "interrupted by SIGTERM" in lines[-1], (log, lines[-5:])
    assert not list(setup["models"].glob("*/cache.json"))  # nothing counts as done


def test_a_second_sweep_of_the_folder_is_one_line_naming_the_running_one(setup):
    """Issue 34, item 7: not Snakemake's LockException advising --unlock; the running sweep's record is untouched."""
    proc = setup["start"]()
    wait_for((setup["models"] / "worker.pid").is_file, 180, "a report's notebook to start")
    record = setup["results"] / "RUN_RECORD.md"
    record.write_text("the running sweep's record\n")
    second = setup["start"](seconds=1)
    out, _ = second.communicate(timeout=120)
    lines = [line for line in out.splitlines() if line.strip()]
    assert second.returncode == 1, out
    assert len(lines) == 1 and f"pid {proc.pid}, running" in lines[0] and f"kill -INT {proc.pid}" in lines[0], out
    assert "LockException" not in out and "--unlock" not in out
    assert record.read_text() == "the running sweep's record\n"
    assert proc.poll() is None  # the first one goes on
