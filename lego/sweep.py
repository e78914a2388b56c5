"""The sweep: plan the runs of the ablation notebooks, execute them with papermill, resume, record.

One run = one ablation notebook (`lego.ablations`) executed for one grid value and seed into
results/<ablation>/<run-id>/ (notebook.ipynb executed, config.json, metrics.json, status.json,
figures/, scene.html). A finished run (metrics.json of these parameters and of this run's model) is
skipped; a failed one is recorded in status.json with its error while the others go on; an
interrupted sweep resumes where it stopped. Trained models are shared through `lego.model_cache`,
so each unique model trains once. `write_run_record` writes results/RUN_RECORD.{json,md}.
"""

from __future__ import annotations

import contextlib
import functools
import json
import os
import platform
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

from lego import atomic
from lego.ablations import ABLATIONS, EVAL_VIEWS, NOTEBOOK_DIR, ablation_config, describe_run, params_config, parse_names
from lego.atomic import read_json
from lego.errors import UsageError
from lego.fingerprint import model_key
from lego.paths import project_path, project_root
from lego.views import parse_views



@dataclass
class Run:
    ablation: str
    params: dict[str, Any]  # the notebook parameters, RUN_DIR and MODEL_CACHE included
    run_id: str
    params_hash: str
    run_dir: Path
    model_key: str | None = None

    @property
    def name(self) -> str:
        return f"{self.ablation}/{self.run_id}"

    def config(self):
        """The LegoConfig this run trains (`lego.ablations.params_config` of its parameters)."""
        return params_config(self.ablation, self.params)


def plan(preset: str, data_dir: str, results_dir: str | os.PathLike = "results", *,
         only: Iterable[str] | None = None, seeds: int = 1, eval_views: str = EVAL_VIEWS, max_steps: int = -1,
         model_cache: str = "runs/models") -> list[Run]:
    """Every run of the requested ablations x seeds, in a fixed order (ablation, value, seed)."""
    names = parse_names(only)
    if seeds < 1:
        raise UsageError(f"--seeds {seeds}: expected at least 1")
    parse_views(eval_views, name="--eval-views")
    results = project_path(results_dir)
    runs = []
    for name in names:
        abl = ABLATIONS[name]
        for value in abl.values:
            for seed in range(seeds):
                params = {"PRESET": preset, "DATA_DIR": str(data_dir), "SEED": seed, "EVAL_VIEWS": eval_views,
                          "MAX_STEPS": int(max_steps), abl.param: value}
                info = describe_run(name, **params)
                run_dir = results / name / info["run_id"]
                params.update(RUN_DIR=str(run_dir), MODEL_CACHE=str(project_path(model_cache)))
                cfg = ablation_config(name, preset, value, seed=seed, max_steps=max_steps)
                runs.append(Run(name, params, info["run_id"], info["params_hash"], run_dir,
                                model_key(cfg, data_dir)))
    return runs


def run_status(run: Run) -> str:
    """"done" (metrics.json of these parameters and of this run's model), "failed" (status.json says so)
    or "pending".

    The model key holds the resolved config, the dataset's fingerprint and the training code's, so a
    finished run whose preset, data or training code has changed since is pending again, not reused.
    """
    metrics = read_json(run.run_dir / "metrics.json")
    same_model = run.model_key is None or ((metrics or {}).get("model") or {}).get("key") == run.model_key
    if metrics is not None and metrics.get("params_hash") == run.params_hash and same_model:
        return "done"
    status = read_json(run.run_dir / "status.json")
    if status is not None and status.get("status") == "failed" and status.get("params_hash") == run.params_hash:
        return "failed"
    return "pending"


def _error_line(text: str) -> str:
    """The most telling line of a papermill failure: the exception it reports, else the last line."""
    lines = [ln.strip() for ln in text.strip().splitlines() if ln.strip()]
    for ln in reversed(lines):
        if ("Error" in ln or "Exception" in ln) and not ln.startswith(("File ", "Traceback", "---")):
            return ln[:400]
    return lines[-1][:400] if lines else "unknown error"


_CHILDREN: dict[int, subprocess.Popen] = {}  # papermill processes of this sweep, by pid
_CHILDREN_LOCK = threading.Lock()
_STOPPING = threading.Event()  # set by Ctrl-C: runs whose child is being stopped are "interrupted", not "failed"
OWNER_LOCK = ".owner.lock"  # in a run folder: held (flock) by the process executing the run, released when it dies
LOG_FILE = "papermill.log"  # in a run folder while it runs; kept after a failure


@contextlib.contextmanager
def run_owner(run: Run, log=print):
    """Own the run folder for the block: an exclusive flock on RUN_DIR/.owner.lock. If another live
    process owns it (a second sweep on the same results, or the papermill child of a killed sweep),
    wait until it lets go. Yields the lock's file descriptor, which `execute` passes on to papermill so
    that the folder stays owned as long as the run's own process lives, even if this sweep dies."""
    import fcntl

    run.run_dir.mkdir(parents=True, exist_ok=True)
    fd = os.open(run.run_dir / OWNER_LOCK, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            log(f"waiting   {run.name}: another process is executing it")
            fcntl.flock(fd, fcntl.LOCK_EX)
        yield fd
    finally:
        os.close(fd)


def execute(run: Run, *, threads: int | None = None, timeout: float | None = None, kernel: str = "python3",
            notebook_dir: str | os.PathLike | None = None, log=print) -> dict[str, Any]:
    """Execute the run's notebook with papermill in a child process; write status.json; return it.

    The executed notebook is RUN_DIR/notebook.ipynb. A run succeeds when papermill exits 0 and the
    notebook wrote metrics.json with this run's params_hash; otherwise status.json records the error.
    The run folder is owned (`run_owner`) while it runs; a run another process finished meanwhile is
    not executed again (status "ok", "elsewhere": true). The child's output goes to RUN_DIR/papermill.log,
    not a pipe, so processes it leaves behind can never block the sweep.
    """
    nb_dir = Path(notebook_dir) if notebook_dir else project_root() / NOTEBOOK_DIR
    source = nb_dir / f"{run.ablation}.ipynb"
    with run_owner(run, log) as owner_fd:
        if run_status(run) == "done":
            return {"ablation": run.ablation, "run_id": run.run_id, "params_hash": run.params_hash, "status": "ok",
                    "elsewhere": True, "wall_seconds": 0.0}
        (run.run_dir / "metrics.json").unlink(missing_ok=True)
        started = time.strftime("%Y-%m-%dT%H:%M:%S")
        base = {"ablation": run.ablation, "run_id": run.run_id, "params_hash": run.params_hash, "params": run.params,
                "model_key": run.model_key, "started": started}
        atomic.write_json(run.run_dir / "status.json", {**base, "status": "running", "pid": os.getpid()})
        env = {**os.environ, "LEGO_SWEEP": "1", "PYTHONWARNINGS": "ignore::DeprecationWarning"}
        env.pop("LEGO_TINY", None)  # a sweep runs what it was asked; tests ask for tiny explicitly
        if threads:
            env.update(OMP_NUM_THREADS=str(threads), MKL_NUM_THREADS=str(threads))
        cmd = [sys.executable, "-m", "papermill", str(source), str(run.run_dir / "notebook.ipynb"),
               "-y", json.dumps(run.params), "-k", kernel, "--cwd", str(run.run_dir), "--no-progress-bar",
               "--log-level", "WARNING"]
        log_path = run.run_dir / LOG_FILE
        t0 = time.perf_counter()
        rc, stopped = run_child(cmd, log_path, env, timeout, pass_fds=(owner_fd,))
        timed_out = f"\nTimeoutError: run exceeded {timeout:g} s" if stopped else ""
        output = log_path.read_text(errors="replace") + timed_out
        wall = round(time.perf_counter() - t0, 2)
        metrics = read_json(run.run_dir / "metrics.json")
        ok = rc == 0 and metrics is not None and metrics.get("params_hash") == run.params_hash
        status = {**base, "wall_seconds": wall, "finished": time.strftime("%Y-%m-%dT%H:%M:%S"), "returncode": rc}
        if ok:
            status.update(status="ok", model_reused=metrics.get("model", {}).get("reused"),
                          train_seconds=metrics.get("model", {}).get("train_seconds"))
            log_path.unlink(missing_ok=True)
        elif _STOPPING.is_set():
            status.update(status="interrupted")
        else:
            if rc == 0:
                output += "\nRuntimeError: the notebook finished without writing metrics.json for these parameters"
            status.update(status="failed", error=_error_line(output), log_tail=output[-4000:])
        atomic.write_json(run.run_dir / "status.json", status)
        return status


def run_child(cmd: list[str], log_path: Path, env: dict[str, str], timeout: float | None,
              pass_fds: tuple[int, ...] = ()) -> tuple[int, bool]:
    """Run a papermill child in a session of its own, its output into `log_path` (a file, never a pipe,
    so processes it leaves behind cannot block us), registered for `stop_children` while it runs.
    -> (its return code, False), or (-1, True) after stopping it and everything under it at `timeout` seconds."""
    with open(log_path, "w") as log_file:
        proc = subprocess.Popen(cmd, stdout=log_file, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env,
                                start_new_session=True, pass_fds=pass_fds)
    with _CHILDREN_LOCK:
        _CHILDREN[proc.pid] = proc
    try:
        return proc.wait(timeout=timeout), False
    except subprocess.TimeoutExpired:
        terminate_tree(proc)
        return -1, True
    finally:
        with _CHILDREN_LOCK:
            _CHILDREN.pop(proc.pid, None)


def terminate_tree(proc: subprocess.Popen, grace: float = 5.0) -> None:
    """Stop a papermill child and every process under it (its kernel, in a session of its own, and the
    kernel's F-score workers): SIGTERM to all, then SIGKILL to whatever is left after `grace` seconds."""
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


def stop_children() -> None:
    """On Ctrl-C or SIGTERM: mark the sweep as stopping and stop every papermill child it started."""
    _STOPPING.set()
    with _CHILDREN_LOCK:
        children = list(_CHILDREN.values())
    for proc in children:
        terminate_tree(proc)


def mark_interrupted(run: Run) -> None:
    """status.json of a run stopped by Ctrl-C: "interrupted" (pending again for the next sweep)."""
    status = read_json(run.run_dir / "status.json") or {}
    if status.get("status") == "running":
        atomic.write_json(run.run_dir / "status.json", {**status, "status": "interrupted",
                                                        "finished": time.strftime("%Y-%m-%dT%H:%M:%S")})


def model_cached(run: Run) -> bool:
    return (Path(run.params["MODEL_CACHE"]) / str(run.model_key) / "cache.json").is_file()


def next_runnable(todo: list[Run], training: set[str]) -> Run | None:
    """The first run whose model no in-flight run is training (it would only wait on the lock)."""
    return next((r for r in todo if r.model_key is None or r.model_key not in training), None)


# Training time per step of the decoding schemes relative to "lego", on a pretrained stem's cached features
# (`small`, one core each of two workers: train_seconds of the 7,500-step runs of `make tables` at 53a0619,
# results/RUN_RECORD.md: naive 411 s, naive_nar 359, naive_full 301, lego 205 at 12 queries and 4 views).
SCHEME_STEP_COST = {"lego": 1.0, "naive": 2.0, "naive_nar": 1.75, "naive_full": 1.47}
# A step of -S (one view, 3x3 tokens) relative to one of -M at 4 views, on the same features: 309 s for 12,000 steps.
S_STEP_COST = 0.94


def relative_cost(run: Run) -> float:
    """Rough training cost of a run relative to the base model, for scheduling only: the longest runs
    start first, so that the workers finish together; all of it once per training step. On images the
    backbone's cost grows with the training views (0 = drawn from [1, 10): 5 on average) and the decoder's
    with its number of outputs. On a pretrained stem's cached features (stem="pretrained") the backbone
    costs nothing and the views little (8 views 1.12x of 4, measured); the scheme sets the cost
    (`SCHEME_STEP_COST`), and a step of -S costs `S_STEP_COST` of one of -M at 4 views."""
    cfg = run.config()
    views = 5 if cfg.train_views == 0 else cfg.train_views
    steps = cfg.max_steps / 1000 if cfg.max_steps > 0 else 1.0  # each preset's own step count (-S trains longer)
    if cfg.stem == "pretrained":
        per_step = S_STEP_COST if cfg.variant == "s" else 1 + 0.03 * (views - 4)  # -S: its one view included
        return steps * per_step * SCHEME_STEP_COST.get(cfg.scheme, 1.0)
    return steps * (0.5 + views / 8) * (1 + cfg.n_decoder_queries / 64)


def prepare_stems(runs: list[Run], data_dir: str | os.PathLike, *, preset: str = "custom",
                  threads: int | None = None, log=print) -> list[dict[str, Any]]:
    """Make the pretrained stems the runs need (stem="pretrained": one per dataset and stem config,
    `lego.stem.ensure_stem`) before any run starts, with all cores, instead of one run training it
    while the others wait on its lock. -> one record per stem (key, reused, seconds)."""
    import torch

    from lego.stem import ensure_stem, stem_key

    needed: dict[str, Any] = {}
    for run in runs:
        cfg = run.config()
        if cfg.stem == "pretrained":
            needed.setdefault(stem_key(cfg, project_path(data_dir)), cfg)
    out = []
    before = torch.get_num_threads()
    torch.set_num_threads(threads or os.cpu_count() or 1)
    try:
        for key, cfg in needed.items():
            t0 = time.perf_counter()
            # the test features too: each run is evaluated on them (lego.model_cache.evaluate_model)
            stem = ensure_stem(cfg, project_path(data_dir), preset=preset, splits=("train", "val", "test"))
            seconds = round(time.perf_counter() - t0, 1)
            log(f"stem    {key}: {'reused' if stem.reused else 'pretrained'} ({seconds:.0f} s)")
            out.append({"key": key, "reused": stem.reused, "seconds": seconds})
    finally:
        torch.set_num_threads(before)
    return out


@contextlib.contextmanager
def stop_on_sigterm():
    """Within the block, SIGTERM stops the sweep the way Ctrl-C does (children stopped, runs marked
    interrupted): a sweep started in the background by a script ignores SIGINT, and `kill` sends SIGTERM.
    The previous handler is put back afterwards: a notebook kernel or test process that called
    `run_sweep` keeps its own, and processes it forks later do not inherit ours."""
    import signal

    def handler(signum, frame):
        raise KeyboardInterrupt

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def run_sweep(runs: list[Run], *, workers: int = 1, retry_failed: bool = True, progress: bool = True,
              timeout: float | None = None, log=print, notebook_dir: str | os.PathLike | None = None,
              threads: int | None = None, fillers: Sequence[Callable[[Callable], Any]] = ()) -> dict[str, Any]:
    """Execute the pending runs (and failed ones unless retry_failed=False), `workers` at a time.

    Finished runs are skipped. Runs whose model another in-flight run is training wait, so that
    each unique model is trained once while the workers stay busy with other models. Each child
    gets `threads` torch threads (default cores // workers). Ctrl-C stops the children; the next
    call resumes.
    `fillers`: jobs (called with the log function; e.g. `tutorial_jobs`) that take a worker whenever no run can
    start, in their order: after the last run has started, or while the remaining runs wait for a model in
    training. They fill the end of the sweep, where one worker would otherwise wait for the other's last run.
    Returns {"ok", "failed", "skipped", "wall_seconds", "runs": [status per run executed],
    "fillers": [each filler's return value, in their order]}.
    """
    from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait

    from tqdm.auto import tqdm

    if workers < 1:
        raise UsageError(f"--workers {workers}: expected at least 1")
    start = time.perf_counter()
    _STOPPING.clear()
    with stop_on_sigterm():  # SIGTERM turned into KeyboardInterrupt until the sweep returns
        states = {r.name: run_status(r) for r in runs}
        todo = [r for r in runs if states[r.name] == "pending" or (retry_failed and states[r.name] == "failed")]
        todo.sort(key=relative_cost, reverse=True)  # longest first (stable: ties keep the plan's order)
        skipped = len(runs) - len(todo)
        threads = threads or max(1, (os.cpu_count() or 1) // workers)
        executed: list[dict[str, Any]] = []
        bar = tqdm(total=len(runs), initial=skipped, desc="sweep", unit="run", disable=not progress, dynamic_ncols=True)
        training: set[str] = set()  # model keys an in-flight run may be training right now
        pool = ThreadPoolExecutor(max_workers=workers)
        inflight: dict[Any, Run] = {}
        write = bar.write if progress else log
        waiting_fillers = list(enumerate(fillers))
        filling: dict[Any, int] = {}  # in-flight filler -> its index
        filled: dict[int, Any] = {}
        try:
            while todo or inflight or waiting_fillers or filling:
                while len(inflight) + len(filling) < workers:
                    pick = next_runnable(todo, training)
                    if pick is None:
                        if not waiting_fillers:
                            break
                        index, job = waiting_fillers.pop(0)
                        filling[pool.submit(job, write)] = index
                        continue
                    todo.remove(pick)
                    if pick.model_key and not model_cached(pick):
                        training.add(pick.model_key)
                    inflight[pool.submit(execute, pick, threads=threads, timeout=timeout,
                                         notebook_dir=notebook_dir, log=write)] = pick
                done, _ = wait([*inflight, *filling], return_when=FIRST_COMPLETED)
                for fut in done:
                    if fut in filling:
                        filled[filling.pop(fut)] = fut.result()
                        continue
                    run = inflight.pop(fut)
                    training.discard(run.model_key)
                    try:
                        status = fut.result()
                    except Exception as err:  # a failure of the machinery itself, not of the notebook
                        status = {"ablation": run.ablation, "run_id": run.run_id, "params_hash": run.params_hash,
                                  "status": "failed", "error": f"{type(err).__name__}: {err}"}
                        atomic.write_json(run.run_dir / "status.json", status)
                    executed.append(status)
                    if status["status"] == "ok" and status.get("elsewhere"):
                        msg = f"ok      {run.name} (finished by another process)"
                    elif status["status"] == "ok":
                        how = "reused model" if status.get("model_reused") else "trained model"
                        msg = f"ok      {run.name} ({status['wall_seconds']:.0f} s, {how})"
                    else:
                        msg = f"FAILED  {run.name}: {status.get('error')}"
                    write(msg)
                    ok = sum(s["status"] == "ok" for s in executed)
                    bar.set_postfix(ok=ok, failed=len(executed) - ok, skipped=skipped, refresh=False)
                    bar.update()
        except KeyboardInterrupt:
            stop_children()
            for run in inflight.values():
                mark_interrupted(run)
            raise
        finally:
            pool.shutdown(wait=False, cancel_futures=True)
            bar.close()
        ok = sum(s["status"] == "ok" for s in executed)
        return {"ok": ok, "failed": len(executed) - ok, "skipped": skipped,
                "wall_seconds": round(time.perf_counter() - start, 1), "runs": executed,
                "fillers": [filled[i] for i in range(len(fillers))]}




def run_record(runs: list[Run], summary: dict[str, Any], *, preset: str, seeds: int, workers: int,
               data_dir: str) -> dict[str, Any]:
    """What ran, where and how long: commit, preset, seeds, torch, cores, wall time per run and in total."""
    import torch

    from lego.checkpoint import git_commit

    this = {s["run_id"]: s for s in summary["runs"]}
    rows = []
    for r in runs:
        st = read_json(r.run_dir / "status.json") or {}
        m = read_json(r.run_dir / "metrics.json") or {}
        rows.append({"ablation": r.ablation, "run_id": r.run_id, "status": run_status(r),
                     "executed_now": r.run_id in this, "wall_seconds": st.get("wall_seconds"),
                     "model_key": r.model_key, "model_reused": (m.get("model") or {}).get("reused"),
                     "train_seconds": (m.get("model") or {}).get("train_seconds"), "error": st.get("error")})
    trained = {r["model_key"] for r in rows if r["model_reused"] is False}
    return {"git_commit": git_commit(), "command": " ".join(["python -m lego", *sys.argv[1:]]), "preset": preset, "seeds": seeds, "workers": workers, "data_dir": data_dir,
            "torch": torch.__version__, "python": platform.python_version(), "cores": os.cpu_count(),
            "platform": platform.platform(), "finished": time.strftime("%Y-%m-%dT%H:%M:%S"),
            "wall_seconds_total": summary["wall_seconds"], "runs_total": len(rows),
            "runs_ok": sum(r["status"] == "done" for r in rows), "runs_failed": sum(r["status"] == "failed" for r in rows),
            "models_trained": len(trained), "runs": rows}


def invocation_summary(record: dict[str, Any]) -> dict[str, Any]:
    """One line of the record's history: which command ran at which commit, for how long, and what it ran."""
    keys = ("command", "git_commit", "preset", "seeds", "workers", "finished", "wall_seconds_total")
    executed = [r for r in record["runs"] if r["executed_now"]]
    return {**{k: record.get(k) for k in keys}, "runs_executed": len(executed),
            "models_trained": len({r["model_key"] for r in executed if r["model_reused"] is False})}


def write_run_record(record: dict[str, Any], results_dir: str | os.PathLike = "results") -> Path:
    """results/RUN_RECORD.json and RUN_RECORD.md. The invocations of earlier sweeps into the same results
    folder are kept (`invocations`, oldest first), so e.g. adding a seed later keeps the first run's timing,
    and so are the rows of runs this invocation did not plan (e.g. other ablations than `--only`'s) whose
    run folders are still there."""
    results = project_path(results_dir)
    previous = read_json(results / "RUN_RECORD.json") or {}
    history = list(previous.get("invocations") or ([invocation_summary(previous)] if previous.get("runs") else []))
    planned = {(r["ablation"], r["run_id"]) for r in record["runs"]}
    kept = [{**r, "executed_now": False} for r in previous.get("runs") or []
            if (r.get("ablation"), r.get("run_id")) not in planned
            and (results / str(r.get("ablation")) / str(r.get("run_id")) / "metrics.json").is_file()]
    runs = sorted(record["runs"] + kept, key=lambda r: (list(ABLATIONS).index(r["ablation"])
                                                        if r["ablation"] in ABLATIONS else 99))
    record = {**record, "runs": runs, "runs_total": len(runs),
              "runs_ok": sum(r["status"] == "done" for r in runs),
              "runs_failed": sum(r["status"] == "failed" for r in runs),
              "invocations": history + [invocation_summary(record)]}
    atomic.write_json(results / "RUN_RECORD.json", record)
    lines = ["# Run record", "",
             f"- commit `{record['git_commit']}`, preset `{record['preset']}`, seeds {record['seeds']}, "
             f"workers {record['workers']}, data `{record['data_dir']}`",
             f"- torch {record['torch']}, Python {record['python']}, {record['cores']} cores, {record['platform']}",
             f"- command `{record.get('command', '')}`",
             f"- finished {record['finished']}; this invocation took {record['wall_seconds_total']:.0f} s "
             f"({record['wall_seconds_total'] / 60:.1f} min)",
             f"- {record['runs_ok']}/{record['runs_total']} runs finished, {record['runs_failed']} failed, "
             f"{record['models_trained']} models trained", ""]
    for stem in record.get("stems") or []:
        lines += [f"- pretrained stem `{stem['key']}`: {'reused' if stem['reused'] else 'pretrained'} "
                  f"({stem['seconds']:.0f} s, before the runs, all cores)", ""]
    tutorials = record.get("tutorials")
    if tutorials:
        times = ", ".join(f"{k} {v:.0f} s" for k, v in tutorials["seconds"].items())
        lines += [f"- tutorials executed at their defaults into `results/tutorials/`: {len(tutorials['ok'])} ok"
                  f"{', failed: ' + ', '.join(tutorials['failed']) if tutorials['failed'] else ''} ({times})", ""]
    if len(record["invocations"]) > 1:
        lines += ["Every invocation into this results folder, oldest first:", "",
                  "| finished | command | commit | seeds | runs executed | models trained | wall s |",
                  "|---|---|---|---:|---:|---:|---:|"]
        for inv in record["invocations"]:
            lines.append(f"| {inv['finished']} | `{inv['command']}` | `{str(inv['git_commit'])[:7]}` | {inv['seeds']} | "
                         f"{inv['runs_executed']} | {inv['models_trained']} | {inv['wall_seconds_total']:.0f} |")
        lines.append("")
    lines += ["| ablation | run | status | wall s | model | train s |", "|---|---|---|---:|---|---:|"]
    for r in record["runs"]:
        wall = "" if r["wall_seconds"] is None else f"{r['wall_seconds']:.0f}"
        train = "" if r["train_seconds"] is None else f"{r['train_seconds']:.0f}"
        model = {True: "reused", False: "trained", None: ""}[r["model_reused"]]
        status = r["status"] + ("" if r["executed_now"] else " (earlier)") if r["status"] == "done" else r["status"]
        lines.append(f"| {r['ablation']} | `{r['run_id']}` | {status} | {wall} | {model} | {train} |")
    text = "\n".join(lines) + "\n"
    return atomic.write_text(results / "RUN_RECORD.md", text)


# ------------------------------------------------------------------------------------ the tutorials
TUTORIAL_DIR = Path("notebooks")


def tutorial_notebooks(only: Iterable[str] | None = None) -> list[Path]:
    """notebooks/0*.ipynb (the tutorials, in order), or those whose name starts with one of `only` ("01", ...)."""
    found = sorted((project_root() / TUTORIAL_DIR).glob("[0-9][0-9]_*.ipynb"))
    if only:
        want = list(only)
        found = [p for p in found if any(p.name.startswith(w) for w in want)]
        if not found:
            raise UsageError(f"--only {','.join(want)}: no tutorial matches (expected prefixes such as 01,04)")
    return found


def tutorial_jobs(out_dir: str | os.PathLike = "results/tutorials", *, only: Iterable[str] | None = None,
                  timeout: float | None = None, env: dict[str, str] | None = None) -> list[Callable[[Callable], tuple]]:
    """One job per tutorial (`tutorial_notebooks(only)`, in their order), each called with a log function:
    execute the tutorial at its default settings (the `small` preset; models come from the shared cache, so
    during or after the ablation sweep most of them are already trained, or being trained: a tutorial then
    waits on that model's lock) with papermill into OUT_DIR/<name>.ipynb and OUT_DIR/<name>.html
    -> (name, ok, seconds). A tutorial that fails is reported (OUT_DIR/<name>.log); the others go on. Each kernel
    gets one thread (a student's core). `env`: extra environment variables of the kernels (tests pass LEGO_TINY=1).
    `execute_tutorials` runs them; `lego sweep --tutorials` gives them to `run_sweep` as fillers."""
    out = project_path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    base_env = {**os.environ, "PYTHONWARNINGS": "ignore::DeprecationWarning", "OMP_NUM_THREADS": "1",
                "MKL_NUM_THREADS": "1"}  # a student's one core; two threads on a busy 2-core machine crawl
    base_env.pop("LEGO_TINY", None)
    env = {**base_env, **(env or {})}

    def job(source: Path, log) -> tuple[str, bool, float]:
        try:
            return _execute_tutorial(source, out, env, timeout, log)
        except Exception as err:  # the machinery (papermill missing, a full disk, ...): reported like a failure
            log(f"FAILED  tutorial {source.stem}: {type(err).__name__}: {err}")
            return source.stem, False, 0.0

    return [functools.partial(job, source) for source in tutorial_notebooks(only)]


def tutorial_summary(results: Iterable[tuple[str, bool, float]], out_dir: str | os.PathLike) -> dict[str, Any]:
    """The tutorials' (name, ok, seconds) -> {"ok": [...], "failed": [...], "seconds": {name: s}} in their order,
    also merged into OUT_DIR/summary.json (`merged_summary`)."""
    results = list(results)
    summary = {"ok": [n for n, ok, _ in results if ok], "failed": [n for n, ok, _ in results if not ok],
               "seconds": {n: sec for n, _, sec in results}}
    out = project_path(out_dir)
    atomic.write_json(out / "summary.json", merged_summary(atomic.read_json(out / "summary.json"), summary))
    return summary


def execute_tutorials(out_dir: str | os.PathLike = "results/tutorials", *, only: Iterable[str] | None = None,
                      timeout: float | None = None, log=print, env: dict[str, str] | None = None,
                      workers: int = 1) -> dict[str, Any]:
    """Execute the tutorials (`tutorial_jobs`), `workers` at a time, the first ones first (01_quickstart, which
    trains its own model, is the longest) -> `tutorial_summary`."""
    from concurrent.futures import ThreadPoolExecutor

    if workers < 1:
        raise UsageError(f"--workers {workers}: expected at least 1")
    jobs = tutorial_jobs(out_dir, only=only, timeout=timeout, env=env)
    _STOPPING.clear()
    pool = ThreadPoolExecutor(max_workers=workers)
    try:
        futures = [pool.submit(job, log) for job in jobs]
        results = [f.result() for f in futures]
    except KeyboardInterrupt:
        stop_children()
        raise
    finally:
        pool.shutdown(wait=False, cancel_futures=True)
    return tutorial_summary(results, out_dir)


def merged_summary(before: dict[str, Any] | None, now: dict[str, Any]) -> dict[str, Any]:
    """summary.json after executing `now`'s tutorials into a folder whose summary was `before`: the tutorials
    executed now replace their earlier entries, the others (an `--only` run) keep theirs; tutorials' order."""
    status = {}
    if before:
        status = {n: ("ok", before.get("seconds", {}).get(n)) for n in before.get("ok", [])}
        status.update({n: ("failed", before.get("seconds", {}).get(n)) for n in before.get("failed", [])})
    status.update({n: ("ok" if n in now["ok"] else "failed", sec) for n, sec in now["seconds"].items()})
    names = sorted(status)  # tutorial names start with their number
    return {"ok": [n for n in names if status[n][0] == "ok"], "failed": [n for n in names if status[n][0] == "failed"],
            "seconds": {n: status[n][1] for n in names if status[n][1] is not None}}


def _execute_tutorial(source: Path, out: Path, env: dict[str, str], timeout: float | None,
                      log) -> tuple[str, bool, float]:
    """One tutorial into OUT/<name>.ipynb and .html -> (name, ok, seconds); a failure's log stays in OUT/<name>.log."""
    executed, log_path = out / source.name, out / f"{source.stem}.log"
    t0 = time.perf_counter()
    cmd = [sys.executable, "-m", "papermill", str(source), str(executed), "--cwd", str(source.parent),
           "--no-progress-bar", "--log-level", "WARNING"]
    rc, _ = run_child(cmd, log_path, env, timeout)
    seconds = round(time.perf_counter() - t0, 1)
    if rc == 0:
        html = subprocess.run([sys.executable, "-m", "jupyter", "nbconvert", "--to", "html", str(executed)],
                              capture_output=True, text=True)
        if html.returncode == 0:
            log_path.unlink(missing_ok=True)
            log(f"ok      tutorial {source.stem} ({seconds:.0f} s)")
            return source.stem, True, seconds
        log_path.write_text(html.stdout + html.stderr)
    if not _STOPPING.is_set():
        log(f"FAILED  tutorial {source.stem} ({seconds:.0f} s): {_error_line(log_path.read_text(errors='replace'))}"
            f" (log: {log_path})")
    return source.stem, False, seconds
