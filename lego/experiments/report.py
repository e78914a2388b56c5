"""The steps every ablation notebook shares, one call each, so a notebook holds only what a student reads (its
question, its narrative, its `parameters` cell) and names its ablation once.

    run = report.setup(ABLATION, PRESET=..., DATA_DIR=..., SEED=..., ..., <the ablation's parameter>=...)
    model, trained = report.train(run)
    results, baselines = report.evaluate(run, model)       # then figures.run_frame / report.figure
    extra = report.extras(run, model)                       # what its experiment-file entry declares
    report.parts(run, model); report.gallery(run, model)    # the figures of one run
    report.write(run, results, trained, baselines, extra)   # config.json, metrics.json (last)
    report.discussion(run)                                  # the generated discussion of the runs so far
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from lego.base import paths
from lego.experiments import collect, discussion, extras, figures, measure, plan
from lego.experiments.ablations import get_ablation
from lego.jobs import model_cache

TINY = os.environ.get("LEGO_TINY") == "1"  # tests and CI: shrink to the tiny configuration
IN_SWEEP = os.environ.get("LEGO_SWEEP") == "1"  # executed by the workflow: no progress bars


@dataclass
class ReportRun:
    """One run of an ablation as its notebook sees it."""

    ablation: str
    value: Any  # its arm's value of the ablation's parameter
    identity: dict[str, Any]  # plan.run_identity: run id, parameters, their hash
    preset: str
    data_dir: str
    cfg: Any  # the LegoConfig it trains
    views: list[int]  # the view counts it is evaluated at
    run_dir: Path
    model_cache: str
    started: float


def setup(ablation: str, *, PRESET: str, DATA_DIR: str, SEED: int, EVAL_VIEWS: str, MAX_STEPS: int = -1,
          RUN_DIR: str = "", MODEL_CACHE: str = "runs/models", **value: Any) -> ReportRun:
    """The run of `ablation` with these notebook parameters (its own parameter among `value`); with LEGO_TINY=1 it
    shrinks to the tiny configuration. Makes a synthetic dataset that is missing."""
    abl = get_ablation(ablation)
    if abl.param not in value:
        raise KeyError(f"{ablation}: the notebook parameter {abl.param} is missing")
    v = value[abl.param]
    identity = plan.run_identity(ablation, PRESET=PRESET, DATA_DIR=DATA_DIR, SEED=SEED, EVAL_VIEWS=EVAL_VIEWS,
                                 MAX_STEPS=MAX_STEPS, **{abl.param: v})
    if TINY:
        PRESET, DATA_DIR, EVAL_VIEWS, MAX_STEPS = plan.tiny_settings(DATA_DIR, EVAL_VIEWS, MAX_STEPS)
    cfg = plan.ablation_config(ablation, PRESET, v, seed=SEED, max_steps=MAX_STEPS)
    run_dir = paths.project_path(RUN_DIR or f"runs/ablations/{ablation}/{identity['run_id']}")
    model_cache.ensure_data(DATA_DIR)
    run = ReportRun(ablation, v, identity, PRESET, DATA_DIR, cfg, plan.eval_views_for(cfg, EVAL_VIEWS), run_dir,
                    MODEL_CACHE, time.perf_counter())
    print(f"run {identity['run_id']} -> {run_dir}")
    print(f"preset {PRESET}: variant={cfg.variant} scheme={cfg.scheme} n_queries={cfg.n_queries} "
          f"train_views={cfg.train_views} share_layers={cfg.share_layers} layers={cfg.n_enc_layers}+{cfg.n_dec_layers} "
          f"max_steps={cfg.max_steps}; evaluated at {run.views} views")
    return run


def train(run: ReportRun):
    """-> (model, info): the model trained with exactly these parameters, from the shared cache if it is there."""
    model, info = model_cache.train_or_load(run.cfg, run.data_dir, run.model_cache, preset=run.preset,
                                            progress=not IN_SWEEP)
    print(f"{'reused' if info['reused'] else 'trained'} {info['key']}: {info['global_step']} steps, "
          f"{info['train_seconds']} s of training")
    return model, info


def evaluate(run: ReportRun, model, key: str) -> tuple[dict[str, Any], dict[str, Any]]:
    """-> (its test results at every view count, the trivial baselines on the same split)."""
    results = model_cache.evaluate_model(model, run.cfg, run.data_dir, run.views, cache_dir=run.model_cache, key=key)
    return results, model_cache.baselines(run.data_dir, run.cfg.threshold, run.model_cache)


def figure(run: ReportRun, results: dict[str, Any], baselines: dict[str, Any]):
    fig = figures.run_figure(run.ablation, run.value, results, baselines)
    figures.save_png(fig, run.run_dir / "figures" / "iou_fscore.png", close=False)
    return fig


def extra_measures(run: ReportRun, model) -> dict[str, Any]:
    """What the ablation's experiment-file entry declares beyond the metrics by views (`lego.experiments.extras`)."""
    out = extras.measure(run.ablation, model, run.cfg)
    for name, value in out.items():
        print(f"{name}: {value}")
    return out


def parts(run: ReportRun, model):
    """The parts of one test object (a figure, saved in the run folder)."""
    from lego.viz import plot_parts

    item, out = measure.reconstruct_example(model, run.cfg, run.data_dir, views=min(4, max(run.views)))
    fig = plot_parts(out["factors"], threshold=run.cfg.threshold, gt=item["volume"], category=item["category"])
    return figures.save_png(fig, run.run_dir / "figures" / "parts.png", close=False)


def gallery(run: ReportRun, model) -> Path:
    """Three test objects of different categories in 3D: a static gallery and one interactive page each."""
    shown = min(4, max(run.views))
    examples = measure.example_indices(run.data_dir, n=3)
    for index in examples:
        item, _ = measure.reconstruct_example(model, run.cfg, run.data_dir, views=shown, index=index)
        measure.save_scene(model, run.cfg, run.data_dir, run.run_dir / f"scene-{item['category']}.html", views=shown,
                           index=index)
    path = measure.save_gallery(model, run.cfg, run.data_dir, run.run_dir / "figures" / "reconstructions.png",
                                views=shown, indices=examples)
    print(f"interactive 3D pages: {', '.join(p.name for p in sorted(run.run_dir.glob('scene-*.html')))} in {run.run_dir}")
    return path


def write(run: ReportRun, results: dict[str, Any], trained: dict[str, Any], baselines: dict[str, Any],
          extra: dict[str, Any]) -> Path:
    """config.json, then metrics.json (atomically, last: its presence means the run finished)."""
    metrics = measure.run_metrics(run.identity, run.cfg, run.preset, results, trained, baselines, extra=extra,
                                  wall_seconds=round(time.perf_counter() - run.started, 1))
    path = measure.write_run(run.run_dir, metrics, run.cfg, run.preset, per_object=results["per_object"])
    print(path)
    return path


def discussion_markdown(run: ReportRun) -> str:
    """The generated discussion of every finished run of this ablation in this results folder."""
    table = collect.build_table(run.ablation, run.run_dir.parent.parent, collect.load_paper(collect.PAPER_DIR),
                                run.preset)
    return discussion.markdown(table)
