"""The main job on its engine: the Snakemake command line of a sweep, run locally or on SLURM.

`python -m lego sweep` (and `make tables`) call `run`: it builds the command for workflow/Snakefile from
the sweep's settings (`lego.experiments.plan.Settings`), runs Snakemake in the project root, then writes the run
record. Everything a scheduler does (order, parallelism, retries, resuming by outputs, marking
incomplete outputs after a crash, a log per job, submitting to SLURM) is Snakemake's.

    executor "local"  all cores of this machine (`--cores N`), no daemon
    executor "slurm"  every job submitted with sbatch (snakemake-executor-plugin-slurm), each with its
                      rule's resources (threads, mem_mb, runtime, gpu); profile workflow/profiles/slurm
"""

from __future__ import annotations

import contextlib
import functools
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Sequence

from lego.base import processes
from lego.base.atomic import read_json
from lego.base.errors import UsageError
from lego.base.paths import project_path, project_root
from lego.commands import snakemake_args, sweep_lock
from lego.compute.fingerprint import describe_key_mismatch
from lego.experiments import experiment_file, outputs
from lego.experiments.ablations import ABLATIONS
from lego.experiments.graph import notebook_digests
from lego.experiments.plan import Settings

SNAKEFILE = Path("workflow") / "Snakefile"
PROFILES = Path("workflow") / "profiles"
EXECUTORS = ("local", "slurm")
INFORMATIONAL = {"-n", "--dry-run", "--dag", "--rulegraph", "--filegraph", "--summary", "--detailed-summary",
                 "--list-changes", "--lc", "--list-rules", "-l"}  # Snakemake options that run nothing


def config_args(s: Settings) -> list[str]:
    """The settings as Snakemake's `--configfile FILE`: the validated experiment config with the sweep's options
    written onto it (the same file the workflow's jobs read)."""
    return ["--configfile", experiment_file.effective_file(s.to_config(), s)]


def snakemake_command(s: Settings, *, cores: int | None = None, executor: str = "local", jobs: int = 100,
                      dry_run: bool = False, extra: Sequence[str] = (), slurm_partition: str | None = None,
                      slurm_account: str | None = None) -> list[str]:
    """The Snakemake command line of a sweep with these settings."""
    if executor not in EXECUTORS:
        raise UsageError(f"--executor {executor}: expected one of {', '.join(EXECUTORS)}")
    root = project_root()
    cmd = [sys.executable, "-m", "snakemake", "--snakefile", str(root / SNAKEFILE), "--directory", str(root),
           *config_args(s)]  # the rerun triggers: workflow/profiles/default (plain `snakemake` reads it too)
    if executor == "local":
        # one GPU training at a time: it takes every visible GPU through Lightning's DDP (devices="auto")
        cmd += ["--resources", "gpu=1", "--cores", str(cores or os.cpu_count() or 1)]
    else:
        cmd += ["--workflow-profile", str(root / PROFILES / executor), "--jobs", str(jobs)]
        partition = slurm_partition or os.environ.get("LEGO_SLURM_PARTITION")
        account = slurm_account or os.environ.get("LEGO_SLURM_ACCOUNT")
        defaults = ([f"slurm_partition={partition}"] if partition else []) + ([f"slurm_account={account}"] if account else [])
        if defaults:
            cmd += ["--default-resources", *defaults]
    # flags last: an option of several values (--config, --resources, ...) ends at the next option, so the
    # targets in `extra` are never taken for its values
    cmd += ["--rerun-incomplete", "--keep-going", "--show-failed-logs"]
    if dry_run:
        cmd += ["--dry-run"]
    return cmd + list(extra)


def run(s: Settings, *, cores: int | None = None, executor: str = "local", dry_run: bool = False,
        since: float | None = None, extra: Sequence[str] = (), env: dict[str, str] | None = None,
        slurm_partition: str | None = None, slurm_account: str | None = None) -> int:
    """Run the sweep's workflow; afterwards (not after a dry run) write results/RUN_RECORD.{json,md}.
    -> Snakemake's exit status."""
    cmd = snakemake_command(s, cores=cores, executor=executor, dry_run=dry_run, extra=extra,
                            slurm_partition=slurm_partition, slurm_account=slurm_account)
    snakemake_args.check(cmd[3:], extra)  # after `python -m snakemake`: one line for an option it refuses
    informational = dry_run or bool(INFORMATIONAL.intersection(extra))
    with contextlib.nullcontext() if informational else sweep_lock.take(s.results):  # one sweep per results folder
        return _run_and_record(s, cmd, env, executor=executor, cores=cores, since=since, informational=informational)


def _run_and_record(s: Settings, cmd: list[str], env, *, executor: str, cores: int | None, since: float | None,
                    informational: bool) -> int:
    from lego.experiments.plan import Plan
    from lego.experiments.run_record import run_record, write_run_record

    t0 = time.time()
    rc, stopped_by = _run_engine(cmd, env)
    if informational:  # nothing ran: no run record
        return rc
    from lego.base.paths import project_path

    if project_path(s.data).exists():
        record = run_record(Plan.build(s), started=t0, since=since, executor=executor,
                            cores=cores or os.cpu_count() or 1)
        print(f"run record: {write_run_record(record, s.results)}")
    if stopped_by is not None:
        print(f"python -m lego sweep: stopped by signal {stopped_by}; the jobs that were running were stopped "
              "and are not done; the same command resumes", file=sys.stderr)
        return 128 + stopped_by
    return rc


def _run_engine(cmd: list[str], env: dict[str, str] | None) -> tuple[int, int | None]:
    """Run Snakemake in a process group of its own; a SIGINT or SIGTERM to us is passed on as SIGINT to that
    whole group, as a terminal's Ctrl-C would be: Snakemake stops scheduling and marks the running jobs'
    outputs incomplete, and each local job stops (`lego.experiments.tasks.run_child` stops a notebook's kernel too).
    The SLURM executor cancels its jobs with scancel. -> (Snakemake's exit status, the signal or None)."""
    import signal

    # a session of its own: a terminal's Ctrl-C reaches Snakemake and its jobs once, from us, not twice
    # and SIGINT restored: a sweep started in the background by a script (`cmd &`, nohup) inherits SIGINT ignored,
    # and Snakemake and its jobs would ignore the stop we pass on
    # and the engine and its jobs die with us, even by SIGKILL (lego.base.processes)
    proc = subprocess.Popen(cmd, cwd=project_root(), env={**os.environ, **(env or {}), **processes.front_env()},
                            start_new_session=True, preexec_fn=functools.partial(processes.engine_preexec, os.getpid()))
    received: list[int] = []

    def forward(signum, frame):
        received.append(signum)
        if proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGINT)

    previous = {sig: signal.signal(sig, forward) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        while True:
            try:
                rc = proc.wait()
                break
            except KeyboardInterrupt:  # pragma: no cover - the handler above replaces it
                continue
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return rc, (received[0] if received else None)


def status_lines(plan) -> list[str]:
    """One line per run of the plan (its state and model) and a summary: what a dry run shows of ours. A finished
    run that this checkout would make again says why (e.g. its model was keyed by another TRAINING_VERSION)."""
    digests = notebook_digests()
    lines, why_lines = [], []
    trained = {}
    for r in plan.runs:
        m = plan.models[r.model_key]
        trained.setdefault(r.model_key, m.done_path.is_file())
        why = outputs.report_problem(r, digests[r.ablation]) if r.metrics_path.exists() else "not run yet"
        state = "done" if why is None else ("pending" if why == "not run yet" else "redo")
        lines.append(f"{state:8s} {r.name:40s} model {r.model_key}")
        if state == "redo":
            why_lines.append(f"  {r.name}: {why}")
    todo = sum(not v for v in trained.values())
    redo = len(why_lines)
    lines.append(f"{len(plan.runs)} runs ({redo} finished but made again), {len(trained)} distinct models "
                 f"({todo} to train), {len(plan.stems)} pretrained stem(s)")
    if why_lines:
        lines += ["why the finished runs are made again:", *why_lines[:5]]
        if redo > 5:
            lines.append(f"  ... and {redo - 5} more for the same kind of reason")
    return lines


def committed_lines(settings) -> list[str]:
    """Before the dataset exists (a fresh clone): which of the finished runs under the results folder this checkout
    would train again, and why (`describe_key_mismatch`: the identity that keyed their models)."""
    found = [m for name in (settings.only or ABLATIONS) for p in sorted((project_path(settings.results) / name).glob("*/metrics.json"))
             if (m := read_json(p)) is not None]
    why = [line for m in found if (line := describe_key_mismatch(m))]
    lines = [f"{len(found)} finished run(s) under {settings.results}/; {len(why)} of them would be trained again "
             "(the dataset is made first, then the plan says exactly which)"]
    return lines + [f"  {w}" for w in why[:3]] + ([f"  ... and {len(why) - 3} more"] if len(why) > 3 else [])
