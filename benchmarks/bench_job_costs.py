"""What a workflow job costs when its work is already done (its fixed cost), old code beside new, alternating.

    .venv/bin/python benchmarks/bench_job_costs.py --worktree DIR --old REV --new REV \
        --experiment results/small-synthetic-small-draw2/.sweep/experiment.json \
        --model m-lego-q2-tv4-seed0-778295b3ff40 --run query_count/q2-seed0 [--rounds 3]

DIR is a git worktree of this repository with a finished sweep in it (its .venv, data, runs/ and results/): the
model job finds its model trained and evaluated, the confirmation scoring finds its scores, the report executes its
notebook again (its discussion over every finished run of the ablation). For each round the script restores
`lego/` as at REV in DIR (old, then new; the order alternates between rounds), runs each job once and reads its CPU
time (user + system of the job and everything it started: the kernel, the F-score workers) from
resource.getrusage(RUSAGE_CHILDREN). Leaves DIR's lego/ at its HEAD. Last line: one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import time


def cpu_seconds_of(argv: list[str], cwd: str) -> tuple[float, float]:
    """(CPU seconds, wall seconds) of one run of argv (its children included); raises if it fails."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    subprocess.run(argv, cwd=cwd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime, wall


def restore(rev: str, worktree: str) -> None:
    """lego/ of the worktree (index and files) exactly as at `rev`: files `rev` lacks are removed (no overlay)."""
    subprocess.run(["git", "restore", f"--source={rev}", "--staged", "--worktree", "--", "lego"], cwd=worktree,
                   check=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--worktree", required=True)
    ap.add_argument("--old", required=True)
    ap.add_argument("--new", required=True)
    ap.add_argument("--experiment", required=True, help="the sweep's experiment file, relative to the worktree")
    ap.add_argument("--model", required=True, help="a model key the sweep trained")
    ap.add_argument("--run", required=True, help="ABLATION/RUN-ID of a finished run")
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    py = os.path.join(args.worktree, ".venv", "bin", "python")
    jobs = {"lego --help": [py, "-m", "lego", "--help"],
            "model (done)": [py, "-m", "lego", "job", "model", args.model, "--experiment", args.experiment],
            "report": [py, "-m", "lego", "job", "report", args.run, "--experiment", args.experiment],
            "confirm (done)": [py, "-m", "lego", "job", "confirm", args.run, "--experiment", args.experiment]}
    cpu = {rev: {job: [] for job in jobs} for rev in ("old", "new")}
    try:
        for r in range(args.rounds):
            for kind in (("old", "new") if r % 2 == 0 else ("new", "old")):
                rev = getattr(args, kind)
                restore(rev, args.worktree)
                for job, argv in jobs.items():
                    seconds, wall = cpu_seconds_of(argv, args.worktree)
                    cpu[kind][job].append(round(seconds, 2))
                    print(f"round {r + 1} {kind:>3} {job:<15} {seconds:6.2f} CPU-s {wall:6.2f} s wall "
                          f"load {os.getloadavg()[0]:.2f}", flush=True)
    finally:
        restore("HEAD", args.worktree)
    print(f"{'job':<15} {'old CPU-s':>9} {'new CPU-s':>9}  (medians of {args.rounds})")
    for job in jobs:
        old, new = statistics.median(cpu["old"][job]), statistics.median(cpu["new"][job])
        print(f"{job:<15} {old:>9.2f} {new:>9.2f}  {old / new:.2f}x")
    print(json.dumps({"old": args.old, "new": args.new, "cpu_seconds": cpu}))


if __name__ == "__main__":
    main()
