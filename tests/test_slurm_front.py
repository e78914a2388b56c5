"""A SLURM sweep's front without a SLURM (issue 34, item 8): what it reads from canned `squeue`/`sinfo` text, when it
says that a node holds its jobs up (once, after a grace period, and once when it is back), that the engine's wait
between status checks is bounded and ends at a stop, and that an engine that ignores a stop is ended. The same on a
real one-node SLURM, slurmd killed mid-job: tests/test_slurm.py (slow)."""

from __future__ import annotations

import asyncio
import inspect
import os
import signal
import sys
import threading
import time
from types import SimpleNamespace

import pytest

from lego.commands import slurm_engine, slurm_front, workflow
from lego.commands.cli import main
from lego.commands.slurm_state import NodeWatch, blocked, expand_hostlist, parse_jobs, parse_nodes

PREFIX = "lego-123-abcdef_"
# squeue -h -o '%i|%j|%T|%P|%N': two jobs of this sweep (one running on vm, one pending), one of another sweep
SQUEUE = f"""12|{PREFIX}0b6f|RUNNING|debug|vm
13|{PREFIX}0b6f|PENDING|debug|
14|lego-999-ffffff_77aa|RUNNING|debug|vm
15|{PREFIX}0b6f|RUNNING|gpu|g[01-02]
"""
# sinfo -h -N -o '%N|%P|%T|%E' as the one-node cluster shows it 30 s and 45 s after `kill slurmd` (measured), and back
SINFO_NOT_RESPONDING = "vm|debug*|mixed*|none\ng01|gpu|allocated|none\ng02|gpu|allocated|none\n"
SINFO_DOWN = "vm|debug*|down*|Not responding\ng01|gpu|allocated|none\ng02|gpu|allocated|none\n"
SINFO_BACK = "vm|debug*|idle|none\ng01|gpu|allocated|none\ng02|gpu|allocated|none\n"


def test_node_lists_expand_as_slurm_writes_them():
    assert expand_hostlist("vm") == ["vm"]
    assert expand_hostlist("n[01-03,7],gpu1") == ["n01", "n02", "n03", "n7", "gpu1"]
    assert expand_hostlist("r[1-2]n[1-2]") == ["r1n1", "r1n2", "r2n1", "r2n2"]
    assert expand_hostlist("") == [] and expand_hostlist("(null)") == []


def test_only_this_sweeps_jobs_are_read_with_their_nodes():
    jobs = parse_jobs(SQUEUE, PREFIX)
    assert [(j.id, j.state, j.partition, j.nodes) for j in jobs] == [
        ("12", "RUNNING", "debug", ("vm",)), ("13", "PENDING", "debug", ()), ("15", "RUNNING", "gpu", ("g01", "g02"))]


def test_node_states_lose_their_suffixes_and_keep_not_responding_and_the_reason():
    vm, g01, _ = parse_nodes(SINFO_DOWN)
    assert (vm.name, vm.partition, vm.state, vm.not_responding, vm.reason) == ("vm", "debug", "down", True,
                                                                               "Not responding")
    assert (g01.state, g01.not_responding, g01.reason) == ("allocated", False, "")
    assert parse_nodes("n1|p|drained|maintenance|by admin\n")[0].reason == "maintenance|by admin"
    assert parse_nodes("n1|p|idle~|none\n")[0].starts_jobs  # powered off: SLURM powers it up for a job


@pytest.mark.parametrize("sinfo, held", [
    (SINFO_BACK, {}),
    (SINFO_NOT_RESPONDING, {"vm": ("12", "13")}),  # the running job on it, and the pending one: no other node
    (SINFO_DOWN, {"vm": ("12", "13")}),
    ("vm|debug*|drained|maintenance\ng01|gpu|mixed|none\ng02|gpu|mixed|none\n", {"vm": ("13",)}),  # 12 finishes
    ("vm|debug*|idle|none\ng01|gpu|allocated|none\ng02|gpu|down*|Not responding\n", {"g02": ("15",)}),
])
def test_a_node_holds_up_the_jobs_on_it_and_the_pending_ones_of_a_partition_it_alone_could_run(sinfo, held):
    found = blocked(parse_jobs(SQUEUE, PREFIX), parse_nodes(sinfo))
    assert {name: ids for name, (_, ids) in found.items()} == held


def test_the_jobs_held_up_are_named_in_order():
    jobs = parse_jobs(f"23|{PREFIX}x|PENDING|debug|\n9|{PREFIX}x|RUNNING|debug|vm\n21|{PREFIX}x|RUNNING|debug|vm\n", PREFIX)
    assert blocked(jobs, parse_nodes(SINFO_DOWN))["vm"][1] == ("9", "21", "23")


def test_a_pending_job_waits_without_a_word_while_one_node_of_its_partition_can_start_it():
    jobs = parse_jobs(f"13|{PREFIX}x|PENDING|debug|\n", PREFIX)
    assert blocked(jobs, parse_nodes("vm|debug|down*|Not responding\nvm2|debug|allocated|none\n")) == {}


def test_the_watch_says_it_once_after_the_grace_period_and_once_when_the_node_is_back():
    watch = NodeWatch(grace=60, restart_hint="start its slurmd again")
    jobs = parse_jobs(SQUEUE, PREFIX)
    t0 = time.mktime((2026, 12, 22, 6, 13, 54, 0, 0, -1))
    assert watch.lines(jobs, parse_nodes(SINFO_NOT_RESPONDING), now=t0) == []  # a failed ping may be a blip
    assert watch.lines(jobs, parse_nodes(SINFO_DOWN), now=t0 + 59) == []
    [line] = watch.lines(jobs, parse_nodes(SINFO_DOWN), now=t0 + 61)
    assert line.startswith("slurm: node vm is down (Not responding): jobs 12, 13, since 06:13:54: ")
    assert "start its slurmd again" in line and "Ctrl-C" in line and "keeps waiting" in line
    assert watch.lines(jobs, parse_nodes(SINFO_DOWN), now=t0 + 200) == []  # said once
    assert watch.lines(jobs, parse_nodes(SINFO_BACK), now=t0 + 300) == [
        "slurm: node vm (idle) can run this sweep's jobs again; the sweep goes on"]
    assert watch.lines(jobs, parse_nodes(SINFO_BACK), now=t0 + 310) == []


def test_a_blip_shorter_than_the_grace_period_says_nothing():
    watch, jobs = NodeWatch(grace=60), parse_jobs(SQUEUE, PREFIX)
    assert watch.lines(jobs, parse_nodes(SINFO_NOT_RESPONDING), now=100) == []
    assert watch.lines(jobs, parse_nodes(SINFO_BACK), now=150) == []
    assert watch.lines(jobs, parse_nodes(SINFO_NOT_RESPONDING), now=200) == []  # a new blip: its own grace
    assert watch.lines(jobs, parse_nodes(SINFO_NOT_RESPONDING), now=255) == []


def test_a_controller_that_does_not_answer_is_said_once_and_its_return_too():
    watch = NodeWatch(grace=30)
    error = "squeue: slurm_load_jobs error: Unable to contact slurm controller (connect failure)"
    assert watch.lines(None, None, now=0, error=error) == []
    [line] = watch.lines(None, None, now=31, error=error)
    assert "controller does not answer" in line and "Unable to contact slurm controller" in line
    assert watch.lines(None, None, now=90, error=error) == []
    assert watch.lines([], [], now=100) == ["slurm: the controller answers again; the sweep goes on"]


def test_the_sweep_names_its_jobs_once_and_keeps_a_users_own_prefix():
    prefix, args = slurm_front.job_name_prefix(["--forcerun", "model"])
    assert args == ["--slurm-jobname-prefix", prefix] and prefix.startswith("lego-")
    assert slurm_front.job_name_prefix(["--slurm-jobname-prefix", "mine"]) == ("mine", [])
    assert slurm_front.job_name_prefix(["--slurm-jobname-prefix=mine"]) == ("mine", [])


def _executor(next_seconds: float, between: float):
    settings = SimpleNamespace(seconds_between_status_checks=between)
    return SimpleNamespace(wait=True, next_seconds_between_status_checks=next_seconds,
                           workflow=SimpleNamespace(remote_execution_settings=settings))


def test_the_engines_wait_between_status_checks_is_bounded_by_the_profiles_interval():
    t0 = time.monotonic()
    asyncio.run(slurm_engine.bounded_sleep(_executor(next_seconds=180, between=1.5)))  # the plugin's longest wait
    assert 1.4 < time.monotonic() - t0 < 3.0


def test_the_engines_wait_ends_within_a_second_of_its_shutdown():
    executor = _executor(next_seconds=180, between=180)
    threading.Timer(0.3, lambda: setattr(executor, "wait", False)).start()
    t0 = time.monotonic()
    asyncio.run(slurm_engine.bounded_sleep(executor))
    assert time.monotonic() - t0 < 0.3 + slurm_engine.WAKE_S + 0.5


def test_the_patch_reaches_the_slurm_executors_wait():
    """The SLURM plugin waits in the interface's RemoteExecutor.sleep (it defines no sleep of its own): the one
    method the engine replaces. Fails when a new plugin or interface moves it."""
    from snakemake_executor_plugin_slurm import Executor
    from snakemake_interface_executor_plugins.executors.remote import RemoteExecutor

    original = RemoteExecutor.sleep
    assert inspect.iscoroutinefunction(original) and "sleep" not in vars(Executor)
    assert "self.sleep()" in inspect.getsource(RemoteExecutor._wait_for_jobs)
    try:
        slurm_engine.patch()
        assert Executor.sleep is slurm_engine.bounded_sleep
    finally:
        RemoteExecutor.sleep = original


def test_the_slurm_sweep_runs_the_bounded_engine_with_its_job_names(tmp_path):
    from lego.experiments.plan import Settings

    cmd = workflow.snakemake_command(Settings(preset="tiny", data=str(tmp_path)), executor="slurm",
                                     slurm_job_prefix=["--slurm-jobname-prefix", "lego-1-aaaaaa"])
    assert cmd[1:3] == ["-m", "lego.commands.slurm_engine"] and cmd[cmd.index("--slurm-jobname-prefix") + 1] == "lego-1-aaaaaa"
    assert workflow.snakemake_command(Settings(preset="tiny", data=str(tmp_path)))[1:3] == ["-m", "snakemake"]


class FakeFront:
    def __init__(self):
        self.calls = []

    def start(self):
        self.calls.append("start")

    def quiet(self):
        self.calls.append("quiet")

    def stop(self):
        self.calls.append("stop")

    def cancel_left(self):
        self.calls.append("cancel_left")
        return ["41", "42"], ""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="POSIX signals")
def test_an_engine_that_ignores_the_stop_is_ended_and_this_sweeps_jobs_are_cancelled(tmp_path, monkeypatch):
    monkeypatch.setattr(workflow, "ENGINE_STOP_GRACE_S", 1.0)
    ready = tmp_path / "ready"
    stubborn = [sys.executable, "-c", "import signal, time, pathlib; signal.signal(signal.SIGINT, signal.SIG_IGN); "
                f"pathlib.Path({str(ready)!r}).touch(); time.sleep(60)"]  # a Snakemake stuck in the plugin's wait

    def ctrl_c():
        deadline = time.monotonic() + 20
        while not ready.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.2)  # the front's handler is in place long before: it is set right after the engine's start
        os.kill(os.getpid(), signal.SIGINT)  # a Ctrl-C to the front (its handler runs in the main thread)

    front = FakeFront()
    threading.Thread(target=ctrl_c, daemon=True).start()
    t0 = time.monotonic()
    rc, stopped_by, cancelled = workflow._run_engine(stubborn, None, front)
    took = time.monotonic() - t0
    assert (rc, stopped_by, cancelled) == (-signal.SIGTERM, signal.SIGINT, (["41", "42"], ""))
    assert took < 10, took  # the grace (1 s) and SIGTERM, not the 60 s the engine would have slept
    assert front.calls == ["start", "quiet", "stop", "cancel_left"]  # silent from the stop on


def test_what_is_left_cancelled_is_this_sweeps_jobs_only(monkeypatch):
    calls = []

    def fake_slurm(*argv):
        calls.append(argv)
        return (SQUEUE, "") if argv[0] == "squeue" else ("", "")

    monkeypatch.setattr(slurm_front, "_slurm", fake_slurm)
    assert slurm_front.SlurmFront(PREFIX[:-1], grace=10).cancel_left() == (["12", "13", "15"], "")
    assert calls[-1] == ("scancel", "12", "13", "15")  # not 14, another sweep's


def test_a_controller_that_cannot_be_asked_is_said_where_nothing_could_be_cancelled(monkeypatch):
    monkeypatch.setattr(slurm_front, "_slurm", lambda *argv: (None, f"{argv[0]}: Unable to contact slurm controller"))
    ids, why = slurm_front.SlurmFront(PREFIX[:-1], grace=10).cancel_left()
    assert ids == [] and why.startswith("squeue: Unable to contact slurm controller; see `squeue -u ")
    assert f"begin with {PREFIX}" in why


@pytest.mark.parametrize("value", ["-1", "nan"])
def test_a_bad_grace_period_is_one_line(value, capsys):
    assert main(["sweep", "--preset", "tiny", "--executor", "slurm", "--slurm-node-grace", value, "--dry-run"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"python -m lego sweep: error: --slurm-node-grace {value}: expected a number of seconds, at least 0"]
