"""The main job on a real SLURM cluster: a one-node SLURM on loopback (scripts/slurm-local.sh, Debian's
slurmctld, slurmd, slurmdbd, MariaDB, munge), the tiny weight-sharing sweep submitted through Snakemake's
SLURM executor, a training job cancelled with `scancel` in the middle of its training; a sweep whose node dies
(slurmd killed mid-job: one line, then Ctrl-C ends it with 130 and its jobs); and that its daemons listen
on loopback only (`ss -ltnp`).

Checks: the cancelled training leaves nothing that counts as done (no cache.json, no finished model.pt) and
the sweep exits non-zero; the next invocation re-runs exactly that job (resuming it) and the sweep then
ends with the same metrics, bit for bit, as the same sweep run locally. Slow (about 5-10 minutes) and needs
root: `make test-all` runs it. The script stops everything it started, whatever the outcome.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from data_fixtures import make_r2n2_dataset

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "slurm-local.sh"
pytestmark = [pytest.mark.slow, pytest.mark.timeout(1800),
              pytest.mark.skipif(not sys.platform.startswith("linux") or os.geteuid() != 0,
                                 reason="a local SLURM needs Linux and root (scripts/slurm-local.sh)")]
STEPS = 300  # long enough (tens of seconds on tiny) to cancel the training in its middle


@pytest.fixture(scope="module")
def cluster():
    env = {**os.environ, "SLURM_LOCAL_DIR": "/tmp/lego-slurm-test"}
    try:
        started = subprocess.run(["bash", str(SCRIPT), "start"], capture_output=True, text=True, env=env, timeout=900)
        assert started.returncode == 0, started.stderr
        line = next(ln for ln in started.stdout.splitlines() if ln.startswith("export SLURM_CONF="))
        env["SLURM_CONF"] = line.split("=", 1)[1].strip().strip("'\"")
        yield env
    finally:
        stopped = subprocess.run(["bash", str(SCRIPT), "stop"], capture_output=True, text=True, env=env, timeout=300)
        assert stopped.returncode == 0, stopped.stderr


def listening(names=("slurmctld", "slurmd", "slurmdbd")) -> dict[str, list[str]]:
    """{daemon: the local addresses it listens on (TCP)}, from `ss -ltnp`."""
    out = subprocess.run(["ss", "-Hltnp"], capture_output=True, text=True, timeout=30, check=True).stdout
    found: dict[str, list[str]] = {name: [] for name in names}
    for line in out.splitlines():
        fields = line.split()
        for name in names:
            if f'(("{name}",' in line:
                found[name].append(fields[3])  # State Recv-Q Send-Q Local-Address:Port Peer ... users:(("name",...
    return found


def test_the_daemons_listen_on_loopback_only(cluster):
    """Issue 34, item 9: slurmctld, slurmd and slurmdbd on 127.0.0.1 (as MariaDB), never on 0.0.0.0 or [::]."""
    found = listening()
    assert all(found.values()), found  # each daemon listens somewhere
    for name, addresses in found.items():
        assert all(a.startswith(("127.0.0.1:", "[::1]:")) for a in addresses), (name, addresses)


def sweep_argv(data: Path, out: Path, *extra: str, steps: int = STEPS) -> list[str]:
    return [sys.executable, "-m", "lego", "sweep", "--preset", "tiny", "--data", str(data), "--only", "weight_sharing",
            "--max-steps", str(steps), "--eval-views", "1", "--results", str(out / "results"),
            "--models", str(out / "models"), "--stems", str(out / "stems"), *extra]


def metrics(out: Path) -> dict[str, dict]:
    found = {}
    for p in sorted((out / "results" / "weight_sharing").glob("*/metrics.json")):
        m = json.loads(p.read_text())
        found[m["run_id"]] = {"overall": m["overall"], "per_category": m["per_category"], "key": m["model"]["key"],
                              "step": m["model"]["global_step"]}
    return found


def squeue(env) -> list[tuple[str, str, str]]:
    out = subprocess.run(["squeue", "-h", "-o", "%i|%T|%k"], capture_output=True, text=True, env=env, timeout=30)
    return [tuple(line.split("|", 2)) for line in out.stdout.splitlines() if line.strip()]


def test_the_sweep_on_slurm_survives_scancel_and_equals_the_local_run(cluster, tmp_path):
    data = make_r2n2_dataset(tmp_path / "boxes")
    local, remote = tmp_path / "local", tmp_path / "slurm"
    run = subprocess.run(sweep_argv(data, local, "--cores", "2"), capture_output=True, text=True, timeout=900)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    expected = metrics(local)
    assert len(expected) == 2 and {m["step"] for m in expected.values()} == {STEPS}

    slurm = ["--executor", "slurm", "--slurm-partition", "debug", "--slurm-account", "lego"]
    first = subprocess.Popen(sweep_argv(data, remote, *slurm), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                             text=True, env=cluster)
    try:
        # wait for a training job that has written its first checkpoint, then cancel it
        victim, key, deadline = None, None, time.monotonic() + 600
        while victim is None and time.monotonic() < deadline:
            for job_id, state, comment in squeue(cluster):
                if state == "RUNNING" and comment.startswith("rule_model_wildcards_"):
                    k = comment[len("rule_model_wildcards_"):]
                    if (remote / "models" / k / "checkpoints" / "last.ckpt").is_file():
                        victim, key = job_id, k
            time.sleep(0.5)
        assert victim is not None, "no training job reached its first checkpoint within 10 minutes"
        subprocess.run(["scancel", victim], check=True, env=cluster, timeout=30)
        out, _ = first.communicate(timeout=900)
    finally:
        if first.poll() is None:
            first.kill()
    assert first.returncode != 0, out[-3000:]
    folder = remote / "models" / key
    assert not (folder / "cache.json").exists()  # the stopped training is not done ...
    import torch

    if (folder / "model.pt").exists():  # ... and what it exported at its checkpoint says so
        assert not torch.load(folder / "model.pt", map_location="cpu", weights_only=True).get("finished")
    assert len(metrics(remote)) <= 1  # the run of the cancelled model has no metrics

    second = subprocess.run(sweep_argv(data, remote, *slurm), capture_output=True, text=True, env=cluster,
                            timeout=900)
    assert second.returncode == 0, second.stdout[-3000:] + second.stderr[-3000:]
    assert (folder / "cache.json").is_file() and json.loads((folder / "cache.json").read_text())["resumed"] is True
    assert metrics(remote) == expected  # the same numbers as the local run, the resumed training included
    assert not squeue(cluster)  # nothing left queued or running
    deadline = time.monotonic() + 60
    while processes_naming(remote) and time.monotonic() < deadline:
        time.sleep(2)
    # nor any process of the cancelled job (its inner Snakemake once outlived it: proctrack/pgid, slurm-local.sh)
    assert not processes_naming(remote)


def slurmd_pid(env) -> int:
    return int((Path(env["SLURM_LOCAL_DIR"]) / "run" / "slurmd.pid").read_text().strip())


def processes_naming(path: Path) -> list[str]:
    """The processes whose command line names `path` (the sweep's front, its engine, its jobs on the node)."""
    import psutil

    found = []
    for p in psutil.process_iter(["pid", "cmdline"]):
        cmdline = " ".join(p.info["cmdline"] or [])
        if str(path) in cmdline and p.pid != os.getpid():
            found.append(f"{p.pid}: {cmdline[:160]}")
    return found


def test_a_sweep_whose_node_dies_says_so_once_and_stops_on_ctrl_c(cluster, tmp_path):
    """Issue 34, item 8: slurmd killed while a training job runs. Within 2 minutes the sweep prints one line naming
    the node, its state and what to do; a SIGINT then ends it within 45 s with exit 130 and one line; its jobs are
    cancelled (none of them left in squeue once slurmd is back) and no process of it is left."""
    data = make_r2n2_dataset(tmp_path / "boxes")
    out = tmp_path / "dead-node"
    slurm = ["--executor", "slurm", "--slurm-partition", "debug", "--slurm-account", "lego", "--slurm-node-grace", "10"]
    front = subprocess.Popen(sweep_argv(data, out, *slurm, steps=20000), stdout=subprocess.PIPE,
                             stderr=subprocess.STDOUT, text=True, env=cluster, start_new_session=True)
    lines: list[tuple[float, str]] = []
    reader = threading.Thread(target=lambda: lines.extend((time.monotonic(), ln) for ln in front.stdout), daemon=True)
    reader.start()
    killed = False
    try:
        def training():  # a model job past its launch (its inner srun needs slurmd): the training has begun
            return any(state == "RUNNING" and comment.startswith("rule_model_wildcards_") and
                       (out / "models" / comment[len("rule_model_wildcards_"):] / "config.json").is_file()
                       for _, state, comment in squeue(cluster))

        deadline = time.monotonic() + 600
        while time.monotonic() < deadline and not training():
            assert front.poll() is None, "".join(ln for _, ln in lines)[-3000:]
            time.sleep(1)
        assert time.monotonic() < deadline, "no training began within 10 minutes"
        time.sleep(3)
        os.kill(slurmd_pid(cluster), signal.SIGTERM)
        killed, t_kill = True, time.monotonic()

        def said():
            return [(t, ln) for t, ln in list(lines) if ln.startswith("slurm: node ")]

        while not said() and time.monotonic() - t_kill < 120 and front.poll() is None:
            time.sleep(1)
        assert said(), "no line about the dead node within 120 s:\n" + "".join(ln for _, ln in lines)[-3000:]
        [(t_said, line)] = said()
        assert " is down" in line or "not responding" in line, line
        node = subprocess.run(["hostname", "-s"], capture_output=True, text=True).stdout.strip()
        assert line.startswith(f"slurm: node {node} is ") and "slurm-local.sh start" in line and "Ctrl-C" in line

        time.sleep(3)
        t_int = time.monotonic()
        front.send_signal(signal.SIGINT)
        rc = front.wait(timeout=45)
        took = time.monotonic() - t_int
        reader.join(timeout=10)
        text = "".join(ln for _, ln in lines)
        assert rc == 130, text[-3000:]
        assert took < 45
        assert [ln for _, ln in lines if ln.startswith("python -m lego sweep: ")] == [
            next(ln for _, ln in lines if ln.startswith("python -m lego sweep: stopped by signal 2;"))], text[-3000:]
        assert len(said()) == 1  # said once
        assert not [ln for _, ln in lines if ln.startswith("slurm: ") and "goes on" in ln]  # a stop is no return
        with pytest.raises(ProcessLookupError):
            os.killpg(front.pid, 0)  # nothing of the front's session (its engine, their children) is left
        print(f"\n{line}line {t_said - t_kill:.0f} s after the kill; exit 130 {took:.1f} s after SIGINT; last lines:\n"
              + "".join(ln for _, ln in lines[-3:]))
    finally:
        if front.poll() is None:
            os.killpg(front.pid, signal.SIGKILL)
        if killed:  # slurmd back: it ends what was left on the node of the cancelled jobs
            started = subprocess.run(["bash", str(SCRIPT), "start"], capture_output=True, text=True, env=cluster,
                                     timeout=300)
            assert started.returncode == 0, started.stderr
    deadline = time.monotonic() + 120
    while (squeue(cluster) or processes_naming(out)) and time.monotonic() < deadline:
        time.sleep(2)
    assert not squeue(cluster)  # none of its jobs is left
    assert not processes_naming(out)  # nor any process of it, on the node either
