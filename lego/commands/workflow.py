"""The main job on its engine: the Snakemake command line of a sweep, run locally or on SLURM.

`python -m lego sweep` (and `make tables`) call `run`: it builds the command for workflow/Snakefile from
the sweep's settings (`lego.experiments.plan.Settings`), runs Snakemake in the project root, then writes the run
record. Everything a scheduler does (order, parallelism, retries, resuming by outputs, marking
incomplete outputs after a crash, a log per job, submitting to SLURM) is Snakemake's.

    executor "local"  all cores of this machine (`--cores N`), no daemon
    executor "slurm"  every job submitted with sbatch (snakemake-executor-plugin-slurm), each with its
                      rule's resources (threads, mem_mb, runtime, gpu); profile workflow/profiles/slurm.
                      Snakemake runs as `lego.commands.slurm_engine` (a finished job is noticed within the
                      profile's seconds-between-status-checks; a stop is not held up by the plugin's wait) and
                      the front watches the nodes the jobs need (`lego.commands.slurm_front`)
"""

from __future__ import annotations

import contextlib
import functools
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Sequence

from lego.base import processes
from lego.base.atomic import read_json
from lego.base.errors import UsageError
from lego.base.paths import project_path, project_root
from lego.commands import preflight, snakemake_args, sweep_lock
from lego.commands.slurm_front import SlurmFront, job_name_prefix
from lego.compute.fingerprint import describe_key_mismatch
from lego.experiments import experiment_file, outputs
from lego.experiments.ablations import ABLATIONS
from lego.experiments.graph import notebook_digests
from lego.experiments.plan import Settings, synthetic_size

SNAKEFILE = Path("workflow") / "Snakefile"
PROFILES = Path("workflow") / "profiles"
EXECUTORS = ("local", "slurm")
ENGINE_JOBS_GRACE_S = 10.0  # a job of a killed engine still there this long after its SIGTERM gets SIGKILL
ENGINE_STOP_GRACE_S = 20.0  # a SLURM sweep's engine that has not ended this long after a stop is ended (SIGTERM)
NODE_GRACE_S = 60.0  # how long a node may hold a SLURM sweep's jobs up before the sweep says so
INFORMATIONAL = {"-n", "--dry-run", "--dag", "--rulegraph", "--filegraph", "--summary", "--detailed-summary",
                 "--list-changes", "--lc", "--list-rules", "-l"}  # Snakemake options that run nothing


def config_args(s: Settings) -> list[str]:
    """The settings as Snakemake's `--configfile FILE`: the validated experiment config with the sweep's options
    written onto it (the same file the workflow's jobs read)."""
    return ["--configfile", experiment_file.effective_file(s.to_config(), s)]


def snakemake_command(s: Settings, *, cores: int | None = None, executor: str = "local", jobs: int = 100,
                      dry_run: bool = False, extra: Sequence[str] = (), slurm_partition: str | None = None,
                      slurm_account: str | None = None, slurm_job_prefix: Sequence[str] = (),
                      config: Sequence[str] | None = None, slurm_gpu_partition: str | None = None,
                      forced: Sequence[str] | None = None) -> list[str]:
    """The Snakemake command line of a sweep with these settings (slurm_job_prefix: the options that name its SLURM
    jobs, `slurm_front.job_name_prefix`; config: instead of `config_args`, which writes the experiment file; forced: a
    dry run's --forcerun targets, `_forced_targets` by default)."""
    if executor not in EXECUTORS:
        raise UsageError(f"--executor {executor}: expected one of {', '.join(EXECUTORS)}")
    root = project_root()
    engine = "snakemake" if executor == "local" else "lego.commands.slurm_engine"
    cmd = [sys.executable, "-m", engine, "--snakefile", str(root / SNAKEFILE), "--directory", str(root),
           *(config_args(s) if config is None else config)]  # the rerun triggers: workflow/profiles/default (plain `snakemake` reads it too)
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
        gpu_partition = slurm_gpu_partition or os.environ.get("LEGO_SLURM_GPU_PARTITION")
        if gpu_partition and trains_on_gpu(s):  # only the trainings use a GPU: reports, tables, baselines do not
            cmd += ["--set-resources", f"model:slurm_partition={gpu_partition}"]
        cmd += list(slurm_job_prefix)
    # flags last: an option of several values (--config, --resources, ...) ends at the next option, so the
    # targets in `extra` are never taken for its values
    if dry_run:  # what a real run moves aside and remakes (lego.experiments.outputs), so the plan shown is the real one
        forced = _forced_targets(s) if forced is None else forced
        cmd += ["--forcerun", *forced] if forced else []
    cmd += ["--rerun-incomplete", "--keep-going", "--show-failed-logs"]
    if dry_run:
        cmd += ["--dry-run"]
    return cmd + list(extra)


def trains_on_gpu(s: Settings) -> bool:
    """Whether the sweep's preset trains on a GPU (its model jobs ask for one: `plan.training_resources`)."""
    from lego.base.presets import get_preset
    from lego.experiments.job_resources import training_resources

    return bool(training_resources(get_preset(s.preset))["gpu"])


def _forced_targets(s: Settings) -> list[str]:
    from lego.experiments.graph import Graph

    return Graph(s.to_config()).forced_targets()


def run(s: Settings, *, cores: int | None = None, executor: str = "local", dry_run: bool = False,
        since: float | None = None, extra: Sequence[str] = (), env: dict[str, str] | None = None,
        slurm_partition: str | None = None, slurm_account: str | None = None,
        slurm_node_grace: float = NODE_GRACE_S, slurm_gpu_partition: str | None = None) -> int:
    """Run the sweep's workflow; afterwards (not after a dry run) write results/RUN_RECORD.{json,md}.
    -> Snakemake's exit status."""
    informational = dry_run or bool(INFORMATIONAL.intersection(extra))
    if not informational:
        check_folders(s)  # before any work: one line naming a folder the sweep could not write
    prefix, prefix_args = job_name_prefix(extra) if executor == "slurm" else ("", [])
    options = dict(cores=cores, executor=executor, dry_run=dry_run, extra=extra, slurm_partition=slurm_partition,
                   slurm_account=slurm_account, slurm_job_prefix=prefix_args, slurm_gpu_partition=slurm_gpu_partition,
                   forced=_forced_targets(s) if dry_run else None)  # worked out once: it reads every output
    # after `python -m snakemake`: one line for an option it refuses, before anything is written
    snakemake_args.check(snakemake_command(s, **options, config=["--configfile", "FILE"])[3:], extra)
    cmd = snakemake_command(s, **options)
    front = SlurmFront(prefix, grace=slurm_node_grace) if executor == "slurm" and not informational else None
    with contextlib.nullcontext() if informational else sweep_lock.take_all(s):  # one sweep per results, models, stems folder
        return _run_and_record(s, cmd, env, executor=executor, cores=cores, since=since, informational=informational,
                               front=front, whole_sweep=not extra)


def check_folders(s: Settings) -> None:
    """UsageError (one line naming the folder) for the first folder the sweep writes that it could not: the results
    folder (its runs, tables, run record, and the jobs' logs in <results>/.sweep), the models and stems folders, the
    tutorials' folder, and a synthetic dataset's folder when the sweep makes it. Checked before Snakemake starts: a
    read-only results folder with every run done ended in a traceback from the run record."""
    folders = [("--results", s.results), ("--models", s.models), ("--stems", s.stems)]
    folders += [("--tutorials", s.tutorials)] if s.tutorials else []
    folders += [("--data", d) for d in (s.data, s.confirmation_data) if d and synthetic_size(d) and not project_path(d).exists()]
    for option, folder in folders:
        preflight.writable_folder(project_path(folder), option)


def _run_and_record(s: Settings, cmd: list[str], env, *, executor: str, cores: int | None, since: float | None,
                    informational: bool, front: SlurmFront | None = None, whole_sweep: bool = True) -> int:
    from lego.experiments.plan import Plan
    from lego.experiments.run_record import run_record, write_run_record

    t0 = time.time()
    rc, stopped_by, (cancelled, not_cancelled) = _run_engine(cmd, env, front)
    if informational:  # nothing ran: no run record
        return rc
    unmade = unmade_final_outputs(s) if rc == 0 and stopped_by is None and whole_sweep else []
    if unmade:  # not a decider of "done" (the workflow's check is: lego.experiments.graph), a guard that says so
        what = f"{unmade[0]}" + (f" and {len(unmade) - 1} more of the sweep's outputs" if len(unmade) > 1 else "")
        print(f"python -m lego sweep: Snakemake ended with status 0 without making {what}; expected the sweep's "
              "outputs (see its log under .snakemake/log)", file=sys.stderr)
        rc = 1
    from lego.base.paths import project_path

    if project_path(s.data).exists():
        plan = Plan.build(s)
        if made_since(plan, t0):
            record = run_record(plan, started=t0, since=since, executor=executor, cores=cores or os.cpu_count() or 1)
            print(f"run record: {write_run_record(record, s.results)}")
        else:
            print(f"run record: {s.results}/RUN_RECORD.md left as it is (this invocation made no output)")
    if stopped_by is not None:
        slurm = f" (SLURM jobs {', '.join(cancelled)} of this sweep cancelled)" if cancelled else ""
        slurm += f"; what is left of its SLURM jobs could not be cancelled ({not_cancelled})" if not_cancelled else ""
        print(f"python -m lego sweep: stopped by signal {stopped_by}; the jobs that were running were stopped{slurm} "
              "and are not done; the same command resumes", file=sys.stderr)
        return 128 + stopped_by
    if cancelled or not_cancelled:
        print(f"python -m lego sweep: SLURM jobs {', '.join(cancelled) or '?'} of this sweep outlived its engine; "
              + (f"cancelling them failed ({not_cancelled})" if not_cancelled else "they were cancelled"),
              file=sys.stderr)
    return rc


def made_since(plan, t0: float) -> bool:
    """Whether this invocation made any output of the sweep's plan (a run, a scoring, a model, a stem, the baselines,
    the tables, a tutorial's copy): where it made none (a fresh clone's `make tables`), the committed run record is
    not rewritten."""
    from lego.experiments.outputs import CONFIRMATION_DONE, CONFIRMATION_FOLDER
    from lego.experiments.plan import tutorial_notebooks

    s = plan.settings
    paths = [r.metrics_path for r in plan.runs] + [r.run_dir / CONFIRMATION_FOLDER / CONFIRMATION_DONE for r in plan.runs]
    paths += [m.done_path for m in plan.models.values()] + [plan.stem_path(k) for k in plan.stems]
    paths += [plan.tables_path(), plan.baselines_per_object_path()]
    if s.tutorials:
        paths += [project_path(s.tutorials) / f"{nb.stem}.ipynb" for nb in tutorial_notebooks()]
    return any(p.exists() and p.stat().st_mtime >= t0 for p in paths)


def unmade_final_outputs(s: Settings) -> list[Path]:
    """The sweep's final outputs (the tables; the tutorials' copies where it makes them) that are not there after
    Snakemake ended with status 0: none, unless Snakemake and the workflow's check of its outputs disagree (a stop
    that came as a job wrote its output once left Snakemake 9.27 rerunning that job alone; the workflow now clears
    such a mark where the output is complete, `lego.experiments.graph.Graph.clear_stale_engine_marks`)."""
    from lego.experiments.graph import Graph

    return [p for p in map(project_path, Graph(s.to_config()).final_outputs()) if not p.exists()]


def _run_engine(cmd: list[str], env: dict[str, str] | None,
                front: SlurmFront | None = None) -> tuple[int, int | None, tuple[list[str], str]]:
    """Run Snakemake in a process group of its own; a SIGINT or SIGTERM to us is passed on as SIGINT to that
    whole group, as a terminal's Ctrl-C would be: Snakemake stops scheduling and marks the running jobs'
    outputs incomplete, and each local job stops (`lego.experiments.tasks.run_child` stops a notebook's kernel too).
    The SLURM executor cancels its jobs with scancel. A SLURM sweep (`front`) also watches the nodes its jobs need
    while Snakemake runs, ends Snakemake's group (SIGTERM, then SIGKILL) when it has not ended `ENGINE_STOP_GRACE_S`
    after a stop (it is only waiting on SLURM: the jobs are SLURM's), and cancels whatever is left of this sweep's
    jobs once Snakemake has ended. -> (Snakemake's exit status, the signal or None, (the SLURM jobs cancelled here,
    "" or why what was left could not be cancelled))."""
    # a session of its own: a terminal's Ctrl-C reaches Snakemake and its jobs once, from us, not twice
    # and SIGINT restored: a sweep started in the background by a script (`cmd &`, nohup) inherits SIGINT ignored,
    # and Snakemake and its jobs would ignore the stop we pass on
    # and the engine and its jobs die with us, even by SIGKILL (lego.base.processes)
    proc = subprocess.Popen(cmd, cwd=project_root(), env={**os.environ, **(env or {}), **processes.front_env()},
                            start_new_session=True, preexec_fn=functools.partial(processes.engine_preexec, os.getpid()))
    received: list[int] = []
    stopped_at: list[float] = []

    def forward(signum, frame):
        received.append(signum)
        stopped_at.append(time.monotonic())
        if front is not None:
            front.quiet()
        if proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGINT)

    previous = {sig: signal.signal(sig, forward) for sig in (signal.SIGINT, signal.SIGTERM)}
    cancelled: tuple[list[str], str] = ([], "")
    try:
        if front is not None:
            front.start()
        rc = _wait_engine(proc, stopped_at if front is not None else None)
        if rc < 0 and not received:  # killed from outside (kill -9, the OOM killer): its jobs are orphans now
            rc = _engine_killed(proc.pid, -rc)
    finally:
        if front is not None:
            front.stop()
            cancelled = front.cancel_left()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return rc, (received[0] if received else None), cancelled


def _engine_killed(pgid: int, signum: int, grace: float = ENGINE_JOBS_GRACE_S) -> int:
    """Snakemake (the leader of process group `pgid`) was killed by `signum`, which it could not pass on: end what is
    left of its group, its local jobs, at once (SIGTERM: a training stops after its batch, a report ends its
    notebook's kernel; SIGKILL to whatever is still there `grace` s later), and say so in one line.
    -> 128 + signum, the status of the sweep."""
    for sig, wait in ((signal.SIGTERM, grace), (signal.SIGKILL, 2.0)):
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(pgid, sig)
        end = time.monotonic() + wait
        while _group_alive(pgid) and time.monotonic() < end:
            time.sleep(0.1)
        if not _group_alive(pgid):
            break
    try:
        name = f" ({signal.Signals(signum).name})"
    except ValueError:
        name = ""
    print(f"python -m lego sweep: Snakemake (pid {pgid}) was killed by signal {signum}{name} from outside this "
          "sweep (another process, or the kernel's out-of-memory killer); the jobs it was running were ended and "
          "are not done; the same command resumes", file=sys.stderr, flush=True)
    return 128 + signum


def _group_alive(pgid: int) -> bool:
    """Whether a process of group `pgid` is still there (zombies, which the init process may never reap, do not
    count)."""
    import psutil

    for p in psutil.process_iter(["status"]):
        with contextlib.suppress(psutil.Error, OSError):
            if p.info["status"] != psutil.STATUS_ZOMBIE and os.getpgid(p.pid) == pgid:
                return True
    return False


def _wait_engine(proc: subprocess.Popen, stopped_at: list[float] | None) -> int:
    """Snakemake's exit status. With `stopped_at` (the times of the stops received; a SLURM sweep), an engine still
    there ENGINE_STOP_GRACE_S after the first stop gets SIGTERM, and SIGKILL 5 s later, with its whole group."""
    ended: list[int] = []  # the signals sent to the engine's group
    while True:
        try:
            return proc.wait(timeout=None if stopped_at is None else 0.5)
        except subprocess.TimeoutExpired:
            if not stopped_at:
                continue
            late = time.monotonic() - stopped_at[0] - ENGINE_STOP_GRACE_S
            for signum, after in ((signal.SIGTERM, 0.0), (signal.SIGKILL, 5.0)):
                if late >= after and signum not in ended:
                    ended.append(signum)
                    with contextlib.suppress(ProcessLookupError):
                        os.killpg(proc.pid, signum)
        except KeyboardInterrupt:  # pragma: no cover - the handler above replaces it
            continue


def status_lines(plan) -> list[str]:
    """One line per run of the plan (its report's state and its model) and a count: what a dry run shows of ours
    before Snakemake's own plan (its jobs, and their counts, are what will run: nothing here counts them a second
    time). A finished run that this checkout would make again says why (e.g. its model was keyed by another
    TRAINING_VERSION)."""
    digests = notebook_digests()
    lines, why_lines = [], []
    for r in plan.runs:
        why = outputs.report_problem(r, digests[r.ablation]) if r.metrics_path.exists() else "not run yet"
        state = "done" if why is None else ("pending" if why == "not run yet" else "redo")
        lines.append(f"{state:8s} {r.name:40s} model {r.model_key}")
        if state == "redo":
            why_lines.append(f"  {r.name}: {why}")
    redo = len(why_lines)
    lines.append(f"{len(plan.runs)} runs ({redo} finished but made again), {len(plan.models)} distinct models, "
                 f"{len(plan.stems)} pretrained stem(s); what runs is Snakemake's plan below")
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
