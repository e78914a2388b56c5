"""The main job on a real SLURM cluster: a one-node SLURM on loopback (scripts/slurm-local.sh, Debian's
slurmctld, slurmd, slurmdbd, MariaDB, munge), the tiny weight-sharing sweep submitted through Snakemake's
SLURM executor, a training job cancelled with `scancel` in the middle of its training; and that its daemons listen
on loopback only (`ss -ltnp`).

Checks: the cancelled training leaves nothing that counts as done (no cache.json, no finished model.pt) and
the sweep exits non-zero; the next invocation re-runs exactly that job (resuming it) and the sweep then
ends with the same metrics, bit for bit, as the same sweep run locally. Slow (about 5-10 minutes) and needs
root: `make test-all` runs it. The script stops everything it started, whatever the outcome.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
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


def sweep_argv(data: Path, out: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "lego", "sweep", "--preset", "tiny", "--data", str(data), "--only", "weight_sharing",
            "--max-steps", str(STEPS), "--eval-views", "1", "--results", str(out / "results"),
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
