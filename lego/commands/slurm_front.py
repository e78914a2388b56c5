"""What the front of a SLURM sweep (`python -m lego sweep --executor slurm`) does beside its engine: it names the
sweep's jobs (Snakemake's `--slurm-jobname-prefix`: each job is `<prefix>_<run uuid>`), watches the nodes they need
while the engine waits on them (one line when a node holds them up, `lego.commands.slurm_state`), and cancels
whatever is left of them (scancel, by that name) once the engine has ended, however it ended.

Only this sweep's jobs are touched: other sweeps and other users' jobs have other names.
"""

from __future__ import annotations

import os
import pwd
import secrets
import subprocess
import sys
import threading
from pathlib import Path
from typing import Sequence

from lego.commands.slurm_state import Job, Node, NodeWatch, parse_jobs, parse_nodes

PREFIX_OPTION = "--slurm-jobname-prefix"
WATCH_INTERVAL_S = 10.0  # between two looks at the jobs and their nodes (one squeue and one sinfo)
QUERY_TIMEOUT_S = 20.0  # a SLURM command that takes longer counts as no answer
LOCAL_CLUSTER_MARK = "# written by scripts/slurm-local.sh"  # the first line of the one-node test cluster's config


def job_name_prefix(extra: Sequence[str] = ()) -> tuple[str, list[str]]:
    """(the prefix of this sweep's job names, the Snakemake options that set it): the user's own
    `--slurm-jobname-prefix` after `--` when given (then no option is added), else one unique to this sweep."""
    for i, arg in enumerate(extra):
        if arg == PREFIX_OPTION and i + 1 < len(extra):
            return extra[i + 1], []
        if arg.startswith(PREFIX_OPTION + "="):
            return arg.split("=", 1)[1], []
    prefix = f"lego-{os.getpid()}-{secrets.token_hex(3)}"  # letters, digits and "-": what the plugin allows
    return prefix, [PREFIX_OPTION, prefix]


def _slurm(*argv: str) -> tuple[str | None, str]:
    """(stdout, "") of a SLURM client command, or (None, its one-line complaint)."""
    try:
        done = subprocess.run(list(argv), capture_output=True, text=True, timeout=QUERY_TIMEOUT_S)
    except FileNotFoundError:
        return None, f"{argv[0]} not found"
    except subprocess.TimeoutExpired:
        return None, f"{argv[0]} gave no answer in {QUERY_TIMEOUT_S:.0f} s"
    if done.returncode != 0:
        lines = [line for line in done.stderr.splitlines() if line.strip()]
        return None, f"{argv[0]}: " + (lines[-1].strip() if lines else f"exit status {done.returncode}")
    return done.stdout, ""


def _is_local_cluster() -> bool:
    conf = Path(os.environ.get("SLURM_CONF") or "/etc/slurm/slurm.conf")
    try:
        with conf.open() as f:
            return f.readline().startswith(LOCAL_CLUSTER_MARK)
    except OSError:
        return False


class SlurmFront:
    """The jobs of one SLURM sweep (by the prefix of their names) and a thread that watches the nodes they need."""

    def __init__(self, prefix: str, *, grace: float, interval: float = WATCH_INTERVAL_S, out=None):
        self.prefix = prefix
        self.interval = max(1.0, min(interval, grace / 2 or 1.0))
        hint = ("start its slurmd again (`scripts/slurm-local.sh start`)" if _is_local_cluster()
                else "start its slurmd again (or ask the cluster's admins)")
        self.watch = NodeWatch(grace=grace, restart_hint=hint)
        self.out = out
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def jobs(self) -> tuple[list[Job] | None, str]:
        """(this sweep's jobs that SLURM still holds (pending, running, completing), "") or (None, why not)."""
        text, error = _slurm("squeue", "-h", "-u", pwd.getpwuid(os.getuid()).pw_name, "-o", "%i|%j|%T|%P|%N")
        return (None, error) if text is None else (parse_jobs(text, self.prefix + "_"), "")

    def look(self) -> list[str]:
        """One look at the jobs and their nodes -> the lines to print now."""
        jobs, error = self.jobs()
        nodes: list[Node] | None = []
        if jobs:
            partitions = sorted({j.partition for j in jobs if j.partition})
            text, error = _slurm("sinfo", "-h", "-N", *(["-p", ",".join(partitions)] if partitions else []),
                                 "-o", "%N|%P|%T|%E")
            nodes = None if text is None else parse_nodes(text)
        return self.watch.lines(jobs, nodes, error=error)

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="lego-slurm-watch", daemon=True)
        self._thread.start()

    def quiet(self) -> None:
        """Print nothing more (the sweep is stopping: its jobs go because it cancels them, not because a node is
        back). Safe in a signal handler."""
        self._stop.set()

    def stop(self) -> None:
        self.quiet()
        if self._thread is not None:
            self._thread.join(timeout=QUERY_TIMEOUT_S * 2 + 1)

    def _run(self) -> None:
        while not self._stop.wait(self.interval):
            lines = self.look()
            if self._stop.is_set():
                break
            for line in lines:
                print(line, file=self.out or sys.stderr, flush=True)

    def cancel_left(self) -> tuple[list[str], str]:
        """scancel every job of this sweep that SLURM still holds -> (their ids (none when all ended), "" or why they
        could not be listed or cancelled)."""
        jobs, error = self.jobs()
        ids = [j.id for j in jobs or []]
        if ids:
            _, error = _slurm("scancel", *ids)
        return ids, (f"{error}; see `squeue -u {pwd.getpwuid(os.getuid()).pw_name} -n <name>`: this sweep's job "
                     f"names begin with {self.prefix}_" if error else "")
