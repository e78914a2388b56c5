"""The paper's decoding setting, run once: Naive and Naive-nAR at 4³ patches (512 of them), beside Naive-Full
and LegoFormer (supplementary to the decoding-schemes table; `python -m lego patches`).

The `small` preset's naive schemes predict 8³ patches (`vox_patch = 8`: 64 queries) where the paper predicts
4³ (512). This table trains the two patch schemes at `vox_patch = 4` with everything else of the
decoding-schemes ablation (`lego.experiments.plan.ablation_config("decoding_schemes", ...)`), reuses that
ablation's Naive-Full and LegoFormer models (the same keys: trained once, by whichever runs first), and
measures per scheme:
  - IoU and F-score@1% on the test split at every evaluation view count, per object (kept for the intervals);
  - the training time of the model (`train_seconds` of its cache record) and the cost of one training step
    in a fresh process (`step_cost`: CPU or GPU time and the growth of peak memory during the steps: the
    paper's memory argument, measured);
  - the paired differences that decide the question (patch side 4 against 8 for each patch scheme, and
    LegoFormer against each scheme at 4³), with 95% intervals (`lego.experiments.intervals`).

Stems are pretrained at `plan.STEM_THREADS` and models trained at `plan.TRAIN_THREADS` torch threads, the counts of
the workflow's jobs, so a model here is the one a workflow job makes (training is deterministic at a thread count).
A 4³ arm has its own stem key (`stem.pretraining_config` keeps `vox_patch`, which its LegoFormer pretraining run does
not use); pretrained at the same thread count it is the sweep's stem value for value (on data/synthetic-small both
have `stem_hash` d8f334636b459364), so the 4³ and 8³ arms build on one stem.

Writes results/decoding_patches.{json,md} and results/decoding_patches/<scheme>-p<side>-seed<seed>.csv.gz.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from lego.base import atomic
from lego.base.paths import project_path
from lego.base.presets import apply_overrides
from lego.experiments import intervals
from lego.experiments.plan import ablation_config, eval_views_for

PAPER_PATCH = 4  # the paper's patch side (§3.2: 512 patches of 4³ at 32³)
ARMS = (("naive", PAPER_PATCH), ("naive_nar", PAPER_PATCH), ("naive", None), ("naive_nar", None),
        ("naive_full", None), ("lego", None))  # None: the decoding-schemes ablation's own config (8³ at small)
COMPARE_VIEWS = (1, 4, 20)
RESULTS_NAME = "decoding_patches"

STEP_PROBE = r"""
import json, sys, time, torch
from lego.base.config import LegoConfig
from lego.engine.lit import LitLegoFormer
spec = json.loads(sys.argv[1])
torch.manual_seed(0)
cfg = LegoConfig.from_dict(spec["config"])
device = torch.device(spec["device"])
lit = LitLegoFormer(cfg).to(device)
lit._logging_step = lambda: False
opt = lit.configure_optimizers()["optimizer"]
b, v = cfg.batch_size, spec["views"]
images = torch.randn(b, v, 3, cfg.image_size, cfg.image_size, device=device)
batch = {"volume": (torch.rand(b, cfg.n_vox, cfg.n_vox, cfg.n_vox, device=device) < 0.2).float()}
if cfg.stem == "pretrained":  # training runs on the frozen stem's cached features
    with torch.no_grad():
        batch["features"] = lit.model.embedding.stem_features(images)
else:
    batch["images"] = images
def rss(field):
    for line in open("/proc/self/status"):
        if line.startswith(field):
            return int(line.split()[1]) * 1024
def step():
    loss = lit._shared_step(batch, "train")[0]
    opt.zero_grad(set_to_none=True)
    loss.backward()
    opt.step()
cuda = device.type == "cuda"
if cuda:
    torch.cuda.synchronize(); base = torch.cuda.memory_allocated(device); torch.cuda.reset_peak_memory_stats(device)
else:
    base = rss("VmRSS:")
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")  # VmHWM, the peak resident set, back to the current RSS
step()  # the first step: activations, gradients and the optimizer's state are all allocated in it
if cuda:
    torch.cuda.synchronize()
peak = (torch.cuda.max_memory_allocated(device) if cuda else rss("VmHWM:")) - base
step()  # a warm-up step
start = time.perf_counter()
for _ in range(spec["steps"]):
    step()
if cuda:
    torch.cuda.synchronize()
seconds = (time.perf_counter() - start) / spec["steps"]
print(json.dumps({"step_ms": 1000 * seconds, "peak_memory_mb": peak / 2**20}))
"""


def arm_config(preset: str, scheme: str, patch: int | None, seed: int, max_steps: int = -1):
    cfg = ablation_config("decoding_schemes", preset, scheme, seed=seed, max_steps=max_steps)
    return cfg if patch is None else apply_overrides(cfg, {"vox_patch": patch})


def arm_name(cfg) -> str:
    side = f"-p{cfg.vox_patch}" if cfg.scheme in ("naive", "naive_nar") else ""
    return f"{cfg.scheme}{side}-seed{cfg.seed}"


def step_cost(cfg, *, views: int = 4, steps: int = 5, device: str = "cpu") -> dict[str, Any]:
    """Wall time of a training step (the mean of `steps` after two, batch cfg.batch_size, `views` views, random
    inputs) and the growth of peak memory during the first step, in a fresh process on one thread: the cost of
    the decoder, which is what the schemes change."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    spec = json.dumps({"config": cfg.to_dict(), "views": views, "steps": steps, "device": device})
    proc = subprocess.run([sys.executable, "-c", STEP_PROBE, spec], capture_output=True, text=True, env=env,
                          timeout=3600)
    if proc.returncode != 0:
        return {"error": (proc.stderr.strip().splitlines() or ["?"])[-1][:300]}
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    method = ("CUDA max_memory_allocated" if device.startswith("cuda") else
              "growth of the peak resident set (VmHWM reset via /proc/self/clear_refs)")
    return {**out, "batch": cfg.batch_size, "views": views, "steps": steps, "threads": 1, "device": device,
            "memory_method": f"{method} during the first training step, over the memory before it (model and "
                             "batch): activations, gradients and the optimizer's state"}


def run(preset: str, data_dir: str, results_dir: str = "results", models_dir: str = "runs/models", seed: int = 0,
        eval_views: str = "1,2,3,4,5,8,12,16,20", max_steps: int = -1, progress: bool = False) -> Path:
    """Train (or reuse), evaluate and measure every arm; write the table. Returns the markdown path."""
    from lego.data.shapenet import torch_threads
    from lego.engine.stem import ensure_stem
    from lego.experiments.measure import per_object_csv, read_per_object
    from lego.experiments.plan import STEM_THREADS, TRAIN_THREADS
    from lego.jobs import model_cache

    results = project_path(results_dir)
    folder = results / RESULTS_NAME
    model_cache.ensure_data(data_dir)
    arms = []
    for scheme, patch in ARMS:
        cfg = arm_config(preset, scheme, patch, seed, max_steps)
        name = arm_name(cfg)
        if any(a["name"] == name for a in arms):
            continue
        if cfg.stem == "pretrained":  # the stem at the workflow's thread count: the same stem as the sweep's
            with torch_threads(STEM_THREADS):
                ensure_stem(cfg, project_path(data_dir), preset=preset, progress=progress)
        with torch_threads(TRAIN_THREADS):  # and the model at its own: the same model as a workflow job makes
            model, info = model_cache.train_or_load(cfg, data_dir, models_dir, preset=preset, progress=progress)
        views = eval_views_for(cfg, eval_views)
        t = time.perf_counter()
        res = model_cache.evaluate_model(model, cfg, data_dir, views, cache_dir=models_dir, key=info["key"])
        atomic.write_bytes(folder / f"{name}.csv.gz", per_object_csv(res["per_object"]))
        arms.append({"name": name, "scheme": scheme, "vox_patch": cfg.vox_patch, "outputs": cfg.n_decoder_queries,
                     "model_key": info["key"], "train_seconds": info.get("train_seconds"),
                     "global_step": info.get("global_step"), "eval_seconds": round(time.perf_counter() - t, 1),
                     "overall": res["overall"], "step": step_cost(cfg)})
    frames = {a["name"]: read_per_object(folder / f"{a['name']}.csv.gz") for a in arms}
    record = {"preset": preset, "data": str(data_dir), "seed": seed, "arms": arms,
              "comparisons": comparisons(arms, frames), "command": command_line(preset, data_dir, seed)}
    atomic.write_json(results / f"{RESULTS_NAME}.json", record)
    return atomic.write_text(results / f"{RESULTS_NAME}.md", markdown(record))


def comparisons(arms: list[dict], frames: dict) -> list[dict]:
    """Patch side 4 against 8 for each patch scheme, and LegoFormer against every other arm: paired by object."""
    by = {(a["scheme"], a["vox_patch"]): a["name"] for a in arms}
    lego = next((a["name"] for a in arms if a["scheme"] == "lego"), None)
    pairs = [(n4, n8) for (s, p), n4 in by.items() if p == PAPER_PATCH and s != "lego"
             for (s2, p2), n8 in by.items() if s2 == s and p2 != PAPER_PATCH and s2 in ("naive", "naive_nar")]
    pairs += [(lego, a["name"]) for a in arms if lego and a["name"] != lego]
    out = []
    for a, b in pairs:
        for metric in ("iou", "fscore"):
            for k in COMPARE_VIEWS:
                d, strata = intervals.paired_differences({0: frames[a]}, {0: frames[b]}, metric, k)
                i = intervals.stratified_bootstrap(d, strata)
                if i is not None:
                    out.append({"a": a, "b": b, "metric": metric, "views": k, "mean": i.mean, "low": i.low,
                                "high": i.high, "n_objects": i.n_objects})
    return out


def command_line(preset: str, data_dir: str, seed: int) -> str:
    return f"python -m lego patches --preset {preset} --data {data_dir} --seed {seed}"


def markdown(record: dict) -> str:
    def metric(a, m, k):
        v = (a["overall"].get(str(k)) or {}).get(m)
        return "—" if v is None else f"{v:.3f}"

    lines = ["# Decoding schemes at the paper's 4³ patches (supplementary)", "",
             f"Preset `{record['preset']}`, data `{record['data']}`, seed {record['seed']} (one seed: the intervals "
             "cover the test objects only). Made by `" + record["command"] + "`. Naive-Full and LegoFormer are the "
             "decoding-schemes ablation's own models; the patch schemes are trained at 4³ (512 outputs) and at the "
             "preset's side.", "",
             "| arm | outputs | IoU 1 / 4 / 20 views | F-score 1 / 4 / 20 views | training s | step ms | step peak MB |",
             "|---|---:|---|---|---:|---:|---:|"]
    for a in record["arms"]:
        step = a.get("step") or {}
        ms = f"{step['step_ms']:.0f}" if "step_ms" in step else step.get("error", "—")
        mb = f"{step['peak_memory_mb']:.0f}" if "peak_memory_mb" in step else "—"
        lines.append(f"| {a['name']} | {a['outputs']} | " + " / ".join(metric(a, "iou", k) for k in COMPARE_VIEWS)
                     + " | " + " / ".join(metric(a, "fscore", k) for k in COMPARE_VIEWS)
                     + f" | {a['train_seconds'] or '—'} | {ms} | {mb} |")
    lines += ["", "Training s: the `train_seconds` of each model's cache record, measured by whichever run trained it "
              "under that run's load (so not comparable between arms trained by different runs); the step columns are "
              "measured here, every arm on equal terms.", "",
              "Step: one training step (batch of the preset, 4 views, random inputs) in a fresh process on one "
              "thread; memory: " + next((a["step"].get("memory_method", "") for a in record["arms"]
                                         if a.get("step")), ""), "",
              "Paired differences (a − b, the same test objects; 95% stratified-bootstrap interval):", ""]
    for c in record["comparisons"]:
        i = intervals.Interval(c["mean"], c["low"], c["high"], c["n_objects"], n_seeds=1)
        lines.append(f"- {c['a']} − {c['b']}, {c['metric']} at {c['views']} view{'s' * (c['views'] > 1)}: "
                     f"{i.text()} ({'excludes' if i.excludes_zero() else 'includes'} zero)")
    return "\n".join(lines) + "\n"
