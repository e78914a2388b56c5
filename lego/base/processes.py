"""Whatever a sweep starts dies with it, whichever of its processes is killed (the front, Snakemake, a job).

A local sweep is a chain of processes: `python -m lego sweep` (the front) starts Snakemake in a session of its
own; Snakemake runs each job as `bash -c "python -m lego job ..."`; a report job runs papermill in a session of
its own, and papermill a kernel. A Ctrl-C or SIGTERM to the front is passed on to Snakemake's group
(`lego.commands.workflow`), but a SIGKILL runs no handler, so three links hold the chain together:

- the front -> Snakemake: Snakemake asks the kernel for SIGINT when the front dies (prctl PR_SET_PDEATHSIG,
  `engine_preexec`), and stops as on Ctrl-C;
- Snakemake -> a job: the front names itself in the environment (`FRONT_ENV`, its pid and start time); a job
  that finds that front among its ancestors watches every process between itself and the front
  (`stop_with_sweep`) and, once one is gone, stops itself with SIGTERM (a training stops after its batch, a
  report ends its notebook and kernel), then with SIGKILL if it is still there after `grace` seconds. A job
  without that front among its ancestors (a SLURM job on a node, a job run by hand) watches nothing;
- a job -> papermill and everything under it: the job runs papermill under a guard (`guarded`, this module run
  as `python -m lego.base.processes CMD...`): a subreaper (PR_SET_CHILD_SUBREAPER, so what papermill or its kernel
  leaves behind is re-parented to it, not to init) that gets SIGTERM when its job dies and then ends every
  process under it, as it does when its command ends or it is stopped.

PR_SET_PDEATHSIG and PR_SET_CHILD_SUBREAPER are Linux's; elsewhere the first and last links are left out.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import threading
import time

import psutil

from lego.base.workers import die_with_parent

FRONT_ENV = "LEGO_SWEEP_FRONT"  # "PID:START_TIME" of the `lego sweep` whose engine runs this job


def front_env() -> dict[str, str]:
    """The environment entry by which the jobs of this process's engine know this process (the front)."""
    me = psutil.Process()
    return {FRONT_ENV: f"{me.pid}:{me.create_time()!r}"}


def engine_preexec(front_pid: int) -> None:
    """Popen(preexec_fn=...) of the engine: the default Ctrl-C (a sweep started in the background inherits SIGINT
    ignored) and a SIGINT when the front dies, as if it had passed on a Ctrl-C."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    die_with_parent(front_pid, signum=signal.SIGINT)


PR_SET_CHILD_SUBREAPER = 36  # <linux/prctl.h>


def guarded(cmd: list[str]) -> list[str]:
    """`cmd` run under `guard`: nothing it starts outlives it, its caller or a stop."""
    return [sys.executable, "-m", "lego.base.processes", *cmd]


def guard(cmd: list[str], grace: float = 5.0) -> int:
    """Run `cmd` and end every process under this one (orphans included: this process is their subreaper) when
    `cmd` ends, when this process gets SIGTERM or SIGINT, and when its parent dies (SIGTERM, PR_SET_PDEATHSIG).
    -> `cmd`'s exit status (128 + the signal when stopped)."""
    parent = os.getppid()
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            import ctypes

            ctypes.CDLL(None, use_errno=True).prctl(PR_SET_CHILD_SUBREAPER, 1, 0, 0, 0)

    def stop(signum, frame):
        end_descendants(grace)
        os._exit(128 + signum)

    for signum in (signal.SIGTERM, signal.SIGINT):
        signal.signal(signum, stop)
    die_with_parent(parent, signum=signal.SIGTERM)
    proc = subprocess.Popen(cmd)
    rc = proc.wait()
    end_descendants(grace)
    return rc


def end_descendants(grace: float = 5.0) -> None:
    """SIGTERM to every process under this one, SIGKILL to those left after `grace` seconds; reaps them."""
    with contextlib.suppress(psutil.Error):
        family = psutil.Process().children(recursive=True)
        for p in family:
            with contextlib.suppress(psutil.Error):
                p.terminate()
        _, alive = psutil.wait_procs(family, timeout=grace)
        for p in alive:
            with contextlib.suppress(psutil.Error):
                p.kill()
        psutil.wait_procs(alive, timeout=grace)


def sweep_ancestors(value: str | None = None) -> list[psutil.Process] | None:
    """The processes from this one's parent up to the front that `value` (`FRONT_ENV`'s format; default: this
    process's environment) names, or None when that front is not among this process's ancestors."""
    value = os.environ.get(FRONT_ENV) if value is None else value
    pid_text, _, started = (value or "").partition(":")
    try:
        front_pid, front_started = int(pid_text), float(started)
    except ValueError:
        return None
    chain = []
    with contextlib.suppress(psutil.Error):
        process = psutil.Process().parent()
        while process is not None and process.pid > 1:
            chain.append(process)
            if process.pid == front_pid:
                return chain if abs(process.create_time() - front_started) < 1e-3 else None
            process = process.parent()
    return None


def _alive(process: psutil.Process) -> bool:
    try:
        return process.is_running() and process.status() != psutil.STATUS_ZOMBIE
    except psutil.Error:
        return False


def stop_with_sweep(poll: float = 1.0, grace: float = 60.0) -> threading.Thread | None:
    """In a job of a local sweep: a daemon thread that stops this process once a process between it and the
    sweep's front is gone (SIGTERM, then SIGKILL after `grace` s). None (nothing watched) outside such a sweep."""
    chain = sweep_ancestors()
    if not chain:
        if os.environ.get(FRONT_ENV) and not os.environ.get("SLURM_JOB_ID"):
            # started by a local sweep whose front (or the engine between) is already gone: the job started, or got
            # here, after a SIGKILL of its sweep (a SLURM job on a node never has the front among its ancestors)
            sys.stderr.write("stopping: the sweep that started this job is gone, so this job stops too (run the "
                             "sweep again to redo it)\n")
            sys.stderr.flush()
            os.kill(os.getpid(), signal.SIGTERM)
        return None

    def watch() -> None:
        while True:
            gone = next((p for p in chain if not _alive(p)), None)
            if gone is not None:
                break
            time.sleep(poll)
        sys.stderr.write(f"stopping: process {gone.pid} of the sweep that started this job is gone, so this job "
                         "stops too (run the sweep again to redo it)\n")
        sys.stderr.flush()
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(grace)
        os.kill(os.getpid(), signal.SIGKILL)

    thread = threading.Thread(target=watch, name="lego-stop-with-sweep", daemon=True)
    thread.start()
    return thread


if __name__ == "__main__":  # python -m lego.base.processes CMD...: `guard`
    sys.exit(guard(sys.argv[1:]))
