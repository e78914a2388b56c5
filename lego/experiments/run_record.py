"""results/RUN_RECORD.{json,md}: what ran, where and how long (the provenance Snakemake does not keep).

Per run: its state, the wall time of its report job and of its model's training job (Snakemake's
benchmark files, runs/benchmarks/), whether it was executed by this invocation. Per invocation: the
command, the commit, the executor and cores, the torch threads per job, the total wall time. Earlier
invocations into the same results folder are kept (`invocations`), and so are the rows of runs this
invocation did not plan whose run folders are still there.
"""

from __future__ import annotations

import os
import platform
import re
import sys
import time
from pathlib import Path
from typing import Any

from lego.base import atomic
from lego.base.atomic import read_json
from lego.base.paths import project_path
from lego.experiments.ablations import ABLATIONS
from lego.experiments.plan import STEM_THREADS, TRAIN_THREADS, Plan, Settings


def run_record(plan: Plan, *, started: float, since: float | None = None, executor: str = "local",
               cores: int = 1) -> dict[str, Any]:
    import torch

    from lego.engine.checkpoint import git_commit
    rows = []
    for r in plan.runs:
        m = read_json(r.metrics_path) or {}
        report_s, report_t = job_seconds(plan.settings, "report", r.name)
        train_s, train_t = job_seconds(plan.settings, "model", r.model_key)
        status = r.status()
        rows.append({"ablation": r.ablation, "run_id": r.run_id, "status": status,
                     "executed_now": report_t is not None and report_t >= started, "wall_seconds": report_s,
                     "model_key": r.model_key,
                     "model_trained_now": train_t is not None and train_t >= started,
                     "train_seconds": (m.get("model") or {}).get("train_seconds"), "train_job_seconds": train_s,
                     "error": (read_json(r.run_dir / "status.json") or {}).get("error")
                     if status == "failed" else None})
    stems = []
    for key in plan.stems:
        seconds, t = job_seconds(plan.settings, "stem", key)
        stems.append({"key": key, "seconds": seconds, "made_now": t is not None and t >= started})
    now = time.time()
    s = plan.settings
    return {"git_commit": git_commit(), "command": " ".join(["python -m lego", *sys.argv[1:]]),
            "preset": s.preset, "seeds": s.seeds, "data_dir": s.data, "executor": executor, "cores": cores,
            "threads": {"stem": STEM_THREADS, "training": TRAIN_THREADS, "report": TRAIN_THREADS},
            "torch": torch.__version__, "cpu_capability": torch.backends.cpu.get_cpu_capability(),
            "torch_build": torch_build(), "python": platform.python_version(), "machine_cores": os.cpu_count(),
            "platform": platform.platform(), "finished": time.strftime("%Y-%m-%dT%H:%M:%S"),
            "wall_seconds_total": round(now - (since if since is not None else started), 1),
            "wall_seconds_workflow": round(now - started, 1), "runs_total": len(rows),
            "runs_ok": sum(r["status"] == "done" for r in rows), "runs_failed": sum(r["status"] == "failed" for r in rows),
            "models_trained": len({r["model_key"] for r in rows if r["model_trained_now"]}), "stems": stems,
            "runs": rows}


def torch_build() -> str:
    """torch's BLAS and CUDA in one line (what, with the CPU's instruction set, decides float rounding)."""
    import torch

    found = re.search(r"BLAS_INFO=([A-Za-z0-9_.-]+)", torch.__config__.show())
    return f"BLAS {found.group(1) if found else 'unknown'}, CUDA {torch.version.cuda or 'none'}"


def invocation_summary(record: dict[str, Any]) -> dict[str, Any]:
    """One line of the record's history: which command ran at which commit, for how long, and what it ran."""
    keys = ("command", "git_commit", "preset", "seeds", "executor", "cores", "finished", "wall_seconds_total")
    return {**{k: record.get(k) for k in keys},
            "runs_executed": sum(bool(r.get("executed_now")) for r in record["runs"]),
            "models_trained": record.get("models_trained")}


def write_run_record(record: dict[str, Any], results_dir: str | os.PathLike = "results") -> Path:
    """results/RUN_RECORD.json and RUN_RECORD.md (see the module's docstring)."""
    results = project_path(results_dir)
    previous = read_json(results / "RUN_RECORD.json") or {}
    history = list(previous.get("invocations") or [])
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
    th = record.get("threads") or {}
    lines = ["# Run record", "",
             f"- commit `{record['git_commit']}`, preset `{record['preset']}`, seeds {record['seeds']}, "
             f"data `{record['data_dir']}`",
             f"- executor `{record.get('executor')}` on {record.get('cores')} cores; torch threads per job: stem "
             f"{th.get('stem')}, training {th.get('training')}, report {th.get('report')} (results are identical "
             "at the same thread counts)",
             f"- torch {record['torch']}, Python {record['python']}, {record['machine_cores']} cores, {record['platform']}",
             f"- CPU instruction set used by torch: {record.get('cpu_capability', 'not recorded')}; torch build: "
             f"{record.get('torch_build', 'not recorded')} (bit for bit holds on the same instruction set and build: "
             "another one rounds float sums differently)",
             f"- command `{record.get('command', '')}`",
             f"- finished {record['finished']}; this invocation took {record['wall_seconds_total']:.0f} s "
             f"({record['wall_seconds_total'] / 60:.1f} min)",
             f"- {record['runs_ok']}/{record['runs_total']} runs finished, {record['runs_failed']} failed, "
             f"{record['models_trained']} models trained by this invocation", ""]
    for stem in record.get("stems") or []:
        sec = "" if stem["seconds"] is None else f", {stem['seconds']:.0f} s"
        lines += [f"- pretrained stem `{stem['key']}`: {'made now' if stem['made_now'] else 'earlier'}{sec}", ""]
    if len(record["invocations"]) > 1:
        lines += ["Every invocation into this results folder, oldest first:", "",
                  "| finished | command | commit | seeds | runs executed | models trained | wall s |",
                  "|---|---|---|---:|---:|---:|---:|"]
        for inv in record["invocations"]:
            wall = inv.get("wall_seconds_total")
            lines.append(f"| {inv.get('finished')} | `{inv.get('command')}` | `{str(inv.get('git_commit'))[:7]}` | "
                         f"{inv.get('seeds')} | {inv.get('runs_executed')} | {inv.get('models_trained')} | "
                         f"{'' if wall is None else f'{wall:.0f}'} |")
        lines.append("")
    lines += ["| ablation | run | status | report s | model | train s |", "|---|---|---|---:|---|---:|"]
    for r in record["runs"]:
        wall = "" if r.get("wall_seconds") is None else f"{r['wall_seconds']:.0f}"
        train = "" if r.get("train_seconds") is None else f"{r['train_seconds']:.0f}"
        status = r["status"] + ("" if r.get("executed_now") else " (earlier)") if r["status"] == "done" else r["status"]
        lines.append(f"| {r['ablation']} | `{r['run_id']}` | {status} | {wall} | `{r.get('model_key')}` | {train} |")
    return atomic.write_text(results / "RUN_RECORD.md", "\n".join(lines) + "\n")


def benchmark_seconds(path: Path) -> float | None:
    """The wall seconds of one job from its Snakemake benchmark file (a TSV whose first column is `s`)."""
    try:
        rows = path.read_text().splitlines()
        return round(float(rows[1].split("\t")[0]), 1)
    except (OSError, IndexError, ValueError):
        return None


def job_seconds(s: "Settings", kind: str, name: str) -> tuple[float | None, float | None]:
    """(wall seconds, mtime) of the job `kind` ("report", "model", "stem", "tutorial") named `name`."""
    path = s.benchmarks_dir / f"{kind}-{name.replace('/', '-')}.tsv"
    return benchmark_seconds(path), (path.stat().st_mtime if path.is_file() else None)
