"""The jobs of the main job's workflow (workflow/Snakefile), one function each; `python -m lego job ...` runs them.

    stem       pretrain one stem and extract its features              -> runs/stems/<key>/stem.json
    model      train one unique model, then evaluate it on the test split -> runs/models/<key>/cache.json
    baselines  the trivial baselines of the dataset                     -> runs/models/baselines-....json
    report     execute one ablation notebook with papermill (it loads its model) -> results/<abl>/<run>/metrics.json
    tutorial   execute one tutorial at its defaults                     -> results/tutorials/<name>.ipynb, .html

Each job looks its work up in `lego.experiments.plan` by its key or name, so the workflow and the job never disagree
on a config. The engine schedules, retries, resumes and logs; what it does not do is done here: a
notebook's kernel (in a session of its own) and the kernel's workers are stopped with the job
(`run_child`), and a failed report leaves status.json with the notebook's error for the tables.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from lego.base import atomic
from lego.base.errors import DataError, LegoError, UsageError
from lego.base.paths import project_path, project_root
from lego.base.processes import guarded
from lego.compute.fingerprint import same_model
from lego.experiments import outputs
from lego.experiments.graph import tutorial_digest
from lego.experiments.plan import STEM_THREADS, TRAIN_THREADS, Plan, tutorial_notebooks
from lego.experiments.tutorial import export_html

LOG_FILE = "papermill.log"  # in a run folder while its notebook runs; kept after a failure
# A kernel that dies or stays silent while starting has run no cell: its notebook is started again, up to this
# many times in all (seen once in CI, two reports starting side by side: "Kernel died before replying to
# kernel_info"; the kernel's own error went with the CI machine). Any other failure is the notebook's own.
KERNEL_START_TRIES = 3
KERNEL_START_FAILURES = ("Kernel died before replying to kernel_info", "Kernel didn't respond in")


class JobFailed(LegoError):
    exit_code = 1


def _threads(n: int) -> None:
    import torch

    torch.set_num_threads(n)
    os.environ.update(OMP_NUM_THREADS=str(n), MKL_NUM_THREADS=str(n))


def stem(plan: Plan, key: str) -> dict[str, Any]:
    """Pretrain the stem `key` (STEM_THREADS torch threads, whatever the machine: the stem is then the
    same bit for bit everywhere) and extract the features of every split."""
    from lego.engine.stem import ensure_stem

    if key not in plan.stems:
        raise JobFailed(f"stem {key}: not in this plan (expected one of {', '.join(plan.stems) or 'none'})")
    cfg = plan.stems[key]
    _threads(STEM_THREADS)
    t0 = time.perf_counter()
    made = ensure_stem(cfg, project_path(plan.settings.data), project_path(plan.settings.stems),
                       preset=plan.settings.preset, splits=("train", "val", "test"))
    return {"key": made.key, "reused": made.reused, "seconds": round(time.perf_counter() - t0, 1)}


def model(plan: Plan, key: str) -> dict[str, Any]:
    """Train the model `key` once (resumed from its last checkpoint if a run of this job was stopped)
    and evaluate it at the plan's view counts; the results are kept beside it for every run that shares it."""
    from lego.jobs import model_cache

    m = plan.model(key)
    if not m.resources["gpu"]:
        _threads(m.resources["threads"])
    data = plan.settings.data
    net, info = model_cache.train_or_load(m.config, data, plan.settings.models, preset=m.preset,
                                          stem_cache=plan.settings.stems)
    model_cache.evaluate_model(net, m.config, data, m.eval_views, cache_dir=plan.settings.models, key=key,
                               stem_cache=plan.settings.stems)
    return info


def baselines(plan: Plan) -> Path:
    """The baselines of the plan's dataset (cached next to the models), and their per-object scores under
    results/baselines/ (what the discussion pairs each model's test objects with)."""
    from lego.base import atomic
    from lego.jobs import baselines as trivial
    from lego.jobs import model_cache

    raw = model_cache.baselines_raw(plan.settings.data, plan.runs[0].config.threshold, plan.settings.models)
    atomic.write_bytes(plan.baselines_per_object_path(), trivial.per_object_csv(raw))
    return plan.baselines_path()


def error_line(text: str) -> str:
    """The most telling line of a papermill failure: the exception it reports, else the last line."""
    lines = [ln.strip() for ln in text.strip().splitlines() if ln.strip()]
    for ln in reversed(lines):
        if ("Error" in ln or "Exception" in ln) and not ln.startswith(("File ", "Traceback", "---")):
            return ln[:400]
    return lines[-1][:400] if lines else "unknown error"


def notebook_env(*, tiny: bool = False, **extra: str) -> dict[str, str]:
    """The environment of a notebook job: one torch thread, quiet warnings; LEGO_TINY only where `tiny`
    (a report runs the preset its plan names; a tutorial keeps the caller's LEGO_TINY)."""
    env = {**os.environ, "PYTHONWARNINGS": "ignore::DeprecationWarning", "OMP_NUM_THREADS": str(TRAIN_THREADS),
           "MKL_NUM_THREADS": str(TRAIN_THREADS)}
    if not tiny:
        env.pop("LEGO_TINY", None)
    env.update(extra)
    return env


def confirm(plan: Plan, name: str) -> dict[str, Any]:
    """Score the run `name`'s model on the plan's confirmation test set (evaluation only; `lego.experiments.
    confirmation`): RUN_DIR/confirmation/, evaluation.json last. Its report must be there (its metrics.json names
    the model and the view counts)."""
    import torch

    from lego.experiments import confirmation

    data = plan.settings.confirmation_data
    if not data:
        raise UsageError(f"run {name}: the experiment has no confirmation test set (setting confirmation is \"\"); "
                         "expected a dataset path or \"auto\"")
    run = plan.run(name)
    done = confirmation.evaluate_run(run.run_dir, data, plan.settings.models,
                                     device="cuda" if torch.cuda.is_available() else "cpu")
    if not same_model(done.get("model_key"), run.model_key):
        raise DataError(f"{run.metrics_path}: names model {done.get('model_key')}, this plan trains {run.model_key}; "
                        "expected the run's own report (its folder is remade by the next sweep)")
    return done


def report(plan: Plan, name: str, *, timeout: float | None = None) -> dict[str, Any]:
    """Execute the run `name`'s notebook with papermill into RUN_DIR/notebook.ipynb. It succeeds when
    papermill exits 0 and the notebook wrote metrics.json of these parameters; otherwise status.json
    holds the error (the tables list failed runs) and JobFailed is raised."""
    run = plan.run(name)
    run.run_dir.mkdir(parents=True, exist_ok=True)
    run.metrics_path.unlink(missing_ok=True)
    base = {"ablation": run.ablation, "run_id": run.run_id, "params_hash": run.params_hash, "params": run.params,
            "model_key": run.model_key, "notebook_digest": outputs.file_digest([run.notebook]),
            "started": time.strftime("%Y-%m-%dT%H:%M:%S")}
    cmd = [sys.executable, "-m", "papermill", str(run.notebook), str(run.run_dir / "notebook.ipynb"),
           "-y", json.dumps(run.params), "-k", "python3", "--cwd", str(run.run_dir), "--no-progress-bar",
           "--log-level", "WARNING"]
    log_path = run.run_dir / LOG_FILE
    t0 = time.perf_counter()
    rc = run_notebook(cmd, log_path, notebook_env(LEGO_SWEEP="1"), timeout)
    output = log_path.read_text(errors="replace") + ("\nTimeoutError: the notebook ran past the job's timeout"
                                                     if rc is None else "")
    metrics = atomic.read_json(run.metrics_path)
    status = {**base, "wall_seconds": round(time.perf_counter() - t0, 2),
              "finished": time.strftime("%Y-%m-%dT%H:%M:%S"), "returncode": rc}
    if rc == 0 and metrics is not None and metrics.get("params_hash") == run.params_hash:
        log_path.unlink(missing_ok=True)
        status["status"] = "ok"
        atomic.write_json(run.run_dir / "status.json", status)
        return status
    if rc == 0:
        output += "\nRuntimeError: the notebook finished without writing metrics.json for these parameters"
    run.metrics_path.unlink(missing_ok=True)
    status.update(status="failed", error=error_line(output), log_tail=output[-4000:])
    atomic.write_json(run.run_dir / "status.json", status)
    raise JobFailed(f"{name}: {status['error']} (log: {log_path})")


def tutorial(name: str, out_dir: str | os.PathLike, *, timeout: float | None = None,
             env: dict[str, str] | None = None) -> Path:
    """Execute the tutorial `name` (e.g. 01_quickstart) at its defaults into OUT/<name>.ipynb and .html.
    A failure's log stays in OUT/<name>.log."""
    matches = [p for p in tutorial_notebooks() if p.stem == name]
    if not matches:
        raise JobFailed(f"tutorial {name}: no notebooks/{name}.ipynb "
                        f"(expected one of {', '.join(p.stem for p in tutorial_notebooks())})")
    source = matches[0]
    out = project_path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    executed, log_path = out / source.name, out / f"{name}.log"
    cmd = [sys.executable, "-m", "papermill", str(source), str(executed), "--cwd", str(source.parent),
           "--no-progress-bar", "--log-level", "WARNING"]
    rc = run_notebook(cmd, log_path, notebook_env(tiny=os.environ.get("LEGO_TINY") == "1", **(env or {})), timeout)
    if rc == 0:
        outputs.record_digest(executed, tutorial_digest(name), project_root())
        try:  # the .html beside it, readable offline (no CDN script; MathJax from OUT/mathjax/)
            export_html(executed)
        except Exception as err:  # any failure of the export is this job's failure, with its reason in the log
            log_path.write_text(f"RuntimeError: the HTML export of {executed.name} failed: {err!r}\n")
        else:
            log_path.unlink(missing_ok=True)
            return executed
    raise JobFailed(f"tutorial {name}: {error_line(log_path.read_text(errors='replace'))} (log: {log_path})")


# ------------------------------------------------------------------------------------ child processes
def run_notebook(cmd: list[str], log_path: Path, env: dict[str, str], timeout: float | None = None) -> int | None:
    """`run_child` for a papermill command, started again when its kernel failed to start (KERNEL_START_TRIES
    in all); the log keeps every attempt, the last one at its end."""
    earlier = ""
    for attempt in range(1, KERNEL_START_TRIES + 1):
        rc = run_child(cmd, log_path, env, timeout)
        text = log_path.read_text(errors="replace")
        if rc == 0 or rc is None or not any(m in text for m in KERNEL_START_FAILURES) or attempt == KERNEL_START_TRIES:
            break
        earlier += f"--- attempt {attempt}: the kernel failed to start; starting the notebook again\n{text}\n"
    if earlier:
        log_path.write_text(earlier + f"--- attempt {attempt}\n" + text)
    return rc


def run_child(cmd: list[str], log_path: Path, env: dict[str, str], timeout: float | None = None) -> int | None:
    """Run `cmd` (papermill) in a session of its own, its output into `log_path` (a file, never a pipe,
    so processes it leaves behind cannot block us) -> its return code, or None after `timeout` seconds.
    If this job is stopped (SIGTERM from the engine or SLURM, SIGINT from Ctrl-C), the child and every
    process under it (the kernel, in a session of its own, and the kernel's workers) are stopped first,
    then the job exits with 128 + the signal."""
    with open(log_path, "w") as log_file:
        # under a guard (lego.base.processes): papermill, its kernel and their children end when this job dies
        proc = subprocess.Popen(guarded(cmd), stdout=log_file, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                env=env, start_new_session=True)

    def stop(signum, frame):
        terminate_tree(proc)
        sys.stderr.write(f"stopped by signal {signum}: {cmd[3] if len(cmd) > 3 else cmd[0]} and its kernel ended\n")
        os._exit(128 + signum)

    previous = {s: signal.signal(s, stop) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        return proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        terminate_tree(proc)
        return None
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


def terminate_tree(proc: subprocess.Popen, grace: float = 5.0) -> None:
    """Stop a child and every process under it: SIGTERM to all, then SIGKILL to whatever is left after `grace` s."""
    import psutil

    try:
        root = psutil.Process(proc.pid)
        family = [root, *root.children(recursive=True)]
    except psutil.NoSuchProcess:
        family = []
    for p in family:
        with contextlib.suppress(psutil.NoSuchProcess):
            p.terminate()
    _, alive = psutil.wait_procs(family, timeout=grace)
    for p in alive:
        with contextlib.suppress(psutil.NoSuchProcess):
            p.kill()
    psutil.wait_procs(alive, timeout=grace)
    with contextlib.suppress(subprocess.TimeoutExpired):
        proc.wait(timeout=grace)
