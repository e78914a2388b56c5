"""What SLURM says about a sweep's jobs and the nodes they need, read from `squeue` and `sinfo` text, and the one
line a sweep's front prints when those nodes cannot run its jobs (no SLURM call here: `slurm_front` makes them).

    squeue -h -u USER -o '%i|%j|%T|%P|%N'    -> parse_jobs   (this sweep's jobs: their names start with its prefix)
    sinfo -h -N -p PARTITIONS -o '%N|%P|%T|%E' -> parse_nodes (one row per node and partition, names expanded)
    blocked(jobs, nodes)                       -> {node: the sweep's jobs it holds up}
    NodeWatch.lines(...)                       -> the lines to print now (after a grace period; once; once when back)

A running job is held up by its node when that node is DOWN or NOT_RESPONDING (`*`): SLURM can neither follow nor
end it there. A pending job is held up when no node of its partition can start a job (each is down, drained,
draining, failed, not responding, ...); a pending job in a partition with one usable node merely waits its turn.
"""

from __future__ import annotations

import re
import time
from dataclasses import dataclass, field

STATE_FLAGS = "*~#!%$@^-"  # sinfo's state suffixes; "*" is NOT_RESPONDING
LOST_STATES = {"down"}  # a running job on such a node can neither go on nor end (with NOT_RESPONDING)
NO_START_STATES = {"down", "drain", "drained", "draining", "fail", "failing", "maint", "unknown", "inval", "future",
                   "reboot", "reboot_issued", "reboot_requested"}  # a node that starts no new job
RUNNING_STATES = {"RUNNING", "COMPLETING", "SUSPENDED", "CONFIGURING", "STOPPED", "RESIZING", "SIGNALING",
                  "STAGE_OUT"}  # a job that holds its nodes
PENDING_STATES = {"PENDING", "REQUEUED", "REQUEUE_HOLD", "REQUEUE_FED"}  # a job waiting for a node (again)


@dataclass(frozen=True)
class Job:
    id: str
    name: str
    state: str  # squeue's %T, e.g. RUNNING, PENDING
    partition: str
    nodes: tuple[str, ...]  # expanded; empty while pending


@dataclass(frozen=True)
class Node:
    name: str
    partition: str  # without sinfo's "*" of the default partition
    state: str  # sinfo's %T without its suffixes, lower case: idle, mixed, down, drained, ...
    not_responding: bool
    reason: str  # sinfo's %E; "" for none

    @property
    def label(self) -> str:
        """e.g. "down, not responding (Not responding)" or "drained (maintenance)"."""
        text = self.state + (", not responding" if self.not_responding and self.state != "down" else "")
        return text + (f" ({self.reason})" if self.reason else "")

    @property
    def holds_running_jobs_up(self) -> bool:
        return self.not_responding or self.state in LOST_STATES

    @property
    def starts_jobs(self) -> bool:
        return not self.not_responding and self.state not in NO_START_STATES


def expand_hostlist(text: str) -> list[str]:
    """SLURM's compressed node list as names: "vm" -> [vm]; "n[01-03,7],gpu1" -> [n01, n02, n03, n7, gpu1]."""
    names: list[str] = []
    for item in re.findall(r"(?:[^,\[]|\[[^\]]*\])+", text.strip()):
        names += _expand_item(item)
    return names


def _expand_item(item: str) -> list[str]:
    match = re.search(r"\[([^\]]*)\]", item)
    if match is None:
        return [item] if item and item not in ("(null)", "None") else []
    head, tail = item[:match.start()], _expand_item(item[match.end():]) or [""]
    names = []
    for span in match.group(1).split(","):
        low, _, high = span.partition("-")
        for i in range(int(low), int(high or low) + 1):
            names += [f"{head}{str(i).zfill(len(low))}{rest}" for rest in tail]
    return names


def parse_jobs(text: str, prefix: str) -> list[Job]:
    """The jobs of `squeue -h -o '%i|%j|%T|%P|%N'` whose name starts with `prefix` (this sweep's)."""
    jobs = []
    for line in text.splitlines():
        fields = line.strip().split("|")
        if len(fields) != 5 or not fields[1].startswith(prefix):
            continue
        job_id, name, state, partition, nodes = fields
        jobs.append(Job(job_id, name, state.upper(), partition, tuple(expand_hostlist(nodes))))
    return jobs


def parse_nodes(text: str) -> list[Node]:
    """The rows of `sinfo -h -N -o '%N|%P|%T|%E'` (the reason, last, may hold "|")."""
    nodes = []
    for line in text.splitlines():
        fields = line.strip().split("|", 3)
        if len(fields) != 4:
            continue
        name, partition, state, reason = fields
        base = state.rstrip(STATE_FLAGS).lower()
        nodes.append(Node(name, partition.rstrip("*"), base, "*" in state[len(base):],
                          "" if reason.strip().lower() == "none" else reason.strip()))
    return nodes


def blocked(jobs: list[Job], nodes: list[Node]) -> dict[str, tuple[Node, tuple[str, ...]]]:
    """{node name: (the node, the ids of the jobs it holds up)}: running jobs on a down or not-responding node, and
    pending jobs in a partition none of whose nodes can start a job (each of those nodes holds them up)."""
    by_name = {n.name: n for n in nodes}
    by_partition: dict[str, list[Node]] = {}
    for n in nodes:
        by_partition.setdefault(n.partition, []).append(n)
    held: dict[str, list[str]] = {}
    for job in jobs:
        if job.state in RUNNING_STATES:
            culprits = [by_name[n] for n in job.nodes if n in by_name and by_name[n].holds_running_jobs_up]
        elif job.state in PENDING_STATES:
            members = by_partition.get(job.partition, [])
            culprits = members if members and not any(n.starts_jobs for n in members) else []
        else:
            culprits = []
        for n in culprits:
            held.setdefault(n.name, []).append(job.id)
    return {name: (by_name[name], tuple(sorted(ids, key=lambda i: (len(i), i)))) for name, ids in held.items()}


@dataclass
class NodeWatch:
    """The front's memory of what holds its jobs up. `lines` gets each observation and answers what to print: one
    line once a node has held the sweep's jobs up for `grace` seconds (a brief NOT_RESPONDING between two pings is
    no news), one when the nodes it named are back, and the same for a controller that does not answer.

    The sweep keeps waiting when a node is down (it says so and what to do, once): SLURM decides what happens to the
    jobs there (a slurmd started again picks them up; a node that stays DOWN ends or requeues them, NODE_FAIL, which
    the engine reports), and jobs elsewhere go on; stopping the whole sweep would throw away work that may survive.
    The user stops it with Ctrl-C, which cancels its jobs."""

    grace: float = 60.0
    restart_hint: str = "start its slurmd again"
    _since: float | None = None  # first observation of the current trouble
    _reported: set[str] = field(default_factory=set)  # nodes (or "controller") named in the last line printed

    def lines(self, jobs: list[Job] | None, nodes: list[Node] | None, now: float | None = None,
              error: str = "") -> list[str]:
        """jobs and nodes: this poll's (None with `error` when squeue or sinfo failed)."""
        now = time.time() if now is None else now
        if jobs is None or nodes is None:
            trouble = {"controller": error or "no answer"}
        else:
            trouble = {name: f"{node.label}: job{'s' * (len(ids) > 1)} {', '.join(ids)}"
                       for name, (node, ids) in sorted(blocked(jobs, nodes).items())}
        if not trouble:
            self._since = None
            if not self._reported:
                return []
            back = self._back_line(self._reported, nodes or [])
            self._reported = set()
            return [back]
        self._since = now if self._since is None else self._since
        if now - self._since < self.grace or set(trouble) <= self._reported:
            return []
        self._reported = set(trouble)
        return [self._down_line(trouble, self._since)]

    def _down_line(self, trouble: dict[str, str], since: float) -> str:
        clock = time.strftime("%H:%M:%S", time.localtime(since))
        if "controller" in trouble:
            return (f"slurm: the controller does not answer since {clock} ({trouble['controller']}): the sweep cannot "
                    "follow its jobs; start slurmctld again, or stop the sweep with Ctrl-C; the sweep keeps waiting")
        shown = "; ".join(f"node {name} is {what}" for name, what in list(trouble.items())[:3])
        more = f"; and {len(trouble) - 3} more node(s)" if len(trouble) > 3 else ""
        return (f"slurm: {shown}{more}, since {clock}: those jobs of this sweep cannot run; {self.restart_hint} or "
                "stop the sweep with Ctrl-C (it cancels its jobs; the same command resumes); the sweep keeps waiting")

    @staticmethod
    def _back_line(reported: set[str], nodes: list[Node]) -> str:
        if reported == {"controller"}:
            return "slurm: the controller answers again; the sweep goes on"
        now = {n.name: n for n in nodes}
        names = sorted(reported)
        if all(name in now and now[name].starts_jobs for name in names):
            return (f"slurm: node{'s' * (len(names) > 1)} {', '.join(f'{n} ({now[n].label})' for n in names)} can run "
                    "this sweep's jobs again; the sweep goes on")
        shown = ", ".join(f"{n} ({now[n].label})" if n in now else n for n in names)
        return f"slurm: no job of this sweep waits on {shown} any more; the sweep goes on"
