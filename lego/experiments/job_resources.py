"""What one job of the workflow asks a scheduler for: a training's threads, GPU, memory, time limit and priority.

The plan (`lego.experiments.plan.Model.resources`) and the workflow's rules (workflow/rules/models.smk) read them; a
SLURM sweep submits each training with them (docs/cluster.md).
"""

from __future__ import annotations

from typing import Any

from lego.base.config import LegoConfig
from lego.compute.versions import TRAIN_THREADS

# Seconds per training step of the `small` recipe on one core of the 2-core CPU, on a pretrained stem's cached
# features (train_seconds of `make tables` at 53a0619, results/RUN_RECORD.md: lego 205 s for 7,500 steps, naive
# 411 s, naive_nar 359 s, naive_full 301 s; -S 309 s for 12,000 steps). They set a CPU training's expected time,
# which is its time limit on SLURM and its priority in the workflow (within a seed, the longest trainings first).
STEP_SECONDS = {"lego": 0.0273, "naive": 0.0548, "naive_nar": 0.0479, "naive_full": 0.0401}
S_STEP_SECONDS = 0.0258
# A step's cost grows with the transformer's depth: 4 + 4 layers cost 1.92x the 2 + 1 layers of `small` (1.69x shared;
# benchmarks/bench_step_cost.py --variant n_enc_layers=4,n_dec_layers=4, one thread), about 0.18x per extra layer.
STEP_COST_PER_EXTRA_LAYER = 0.18
SMALL_LAYERS = 3  # `small`: 2 encoder + 1 decoder layers, the depth STEP_SECONDS were measured at


def expected_training_seconds(cfg: LegoConfig) -> float:
    """The expected wall time of training `cfg` on one CPU core (`STEP_SECONDS`; -S: `S_STEP_SECONDS`)."""
    per_step = S_STEP_SECONDS if cfg.variant == "s" else STEP_SECONDS.get(cfg.scheme, STEP_SECONDS["lego"])
    depth = 1 + STEP_COST_PER_EXTRA_LAYER * max(0, cfg.n_enc_layers + cfg.n_dec_layers - SMALL_LAYERS)
    return max(cfg.max_steps, 0) * per_step * depth


# Job priorities (higher first): the jobs every report waits for (dataset, stem, baselines) before any training;
# then seed by seed (a sweep stopped early leaves whole seeds), the longest trainings first within a seed, and a
# report just above its model (its metrics.json lands as soon as the model is done, not after every training).
FIRST = 10**9
SEED_PRIORITY = 10**5  # more than any expected training seconds


def training_priority(cfg: LegoConfig, seconds: float) -> int:
    return (999 - min(cfg.seed, 999)) * SEED_PRIORITY + min(int(seconds), SEED_PRIORITY - 2)


def training_resources(cfg: LegoConfig) -> dict[str, Any]:
    """What one training job asks a scheduler for. A preset that trains on a GPU (accelerator gpu/cuda, or the
    paper presets, which are GPU jobs): one GPU, 8 cores, 32 GB, 48 h. A CPU preset: one core
    (`TRAIN_THREADS`), 3 GB (`small` peaks at 0.6 GB), and 3x its expected time plus 30 min. `priority`
    (`training_priority`: seed by seed, the longest expected training first) orders the engine's jobs."""
    gpu = cfg.accelerator in ("gpu", "cuda") or cfg.backbone == "vgg16"
    if gpu:
        return {"threads": 8, "gpu": 1, "mem_mb": 32_000, "runtime": 48 * 60, "priority": training_priority(cfg, 0)}
    seconds = expected_training_seconds(cfg)
    return {"threads": TRAIN_THREADS, "gpu": 0, "mem_mb": 3_000, "runtime": int(30 + 3 * seconds / 60),
            "priority": training_priority(cfg, seconds)}
