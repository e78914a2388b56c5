"""The ablation discussions are written from the numbers: change a metric in a run folder and the text changes."""

from __future__ import annotations

import numpy as np

from lego.base import atomic
from lego.experiments import ablations, collect, discussion, measure, plan

OBJECTS = [("03001627", f"chair{i}", "chair") for i in range(12)] + [("02691156", f"plane{i}", "airplane")
                                                                     for i in range(8)]


def _run(results, value, seed: int, iou4: float, *, noise: float = 0.01, per_object: bool = True) -> None:
    """A finished weight_sharing run whose 20 objects score iou4 (+- noise) at 4 views and 0.5 at 1 view."""
    abl = ablations.ABLATIONS["weight_sharing"]
    run = plan.run_identity("weight_sharing", PRESET="tiny", DATA_DIR="d", SEED=seed, EVAL_VIEWS="1,4",
                            MAX_STEPS=-1, SHARE_LAYERS=value)
    rng = np.random.default_rng([seed, int(value)])
    ious = {4: iou4 + rng.normal(0, noise, len(OBJECTS)), 1: np.full(len(OBJECTS), 0.5)}
    records = [{"taxonomy_id": t, "model_id": m, "category": c, "iou": {str(k): float(v[i]) for k, v in ious.items()},
                "fscore": {"1": 0.3, "4": 0.3}, "block_coverage": None} for i, (t, m, c) in enumerate(OBJECTS)]
    overall = {str(k): {"iou": float(v.mean()), "fscore": 0.3, "n": len(OBJECTS)} for k, v in ious.items()}
    base = {"category_mean": {"best_train": {"threshold": 0.3, "iou": 0.45, "fscore": 0.2, "per_category": {}}}}
    folder = results / "weight_sharing" / run["run_id"]
    if per_object:
        atomic.write_bytes(folder / measure.PER_OBJECT_FILE, measure.per_object_csv(records))
    atomic.write_json(folder / "metrics.json",
                      {**run, "preset": "tiny", "seed": seed, "views": [1, 4], "overall": overall, "per_category": {},
                       "baselines": base, "extra": {}, "threshold": 0.3, "finished": f"2026-01-0{seed + 1}"})
    assert abl.param == "SHARE_LAYERS"


def _prior(results, iou: float = 0.45) -> None:
    """The category prior's per-object scores on dataset "d" (the runs' DATA_DIR)."""
    from lego.jobs.baselines import per_object_csv

    records = [{"taxonomy_id": t, "model_id": m, "category": c, "iou": {"all": iou}, "fscore": {"all": 0.2}}
               for t, m, c in OBJECTS]
    raw = {"baselines": {"category_mean": {"best_train": {"threshold": 0.3, "per_object": records}}}}
    atomic.write_bytes(plan.baselines_per_object_path(results, "d"), per_object_csv(raw))


def _text(results) -> str:
    table = collect.build_table("weight_sharing", results, collect.load_paper(collect.PAPER_DIR), "tiny")
    return discussion.markdown(table)


def _line(text: str, start: str) -> str:
    return next(line for line in text.splitlines() if line.startswith(start))


def test_the_text_follows_the_metrics(tmp_path):
    results = tmp_path / "results"
    for seed, (vanilla, shared) in enumerate([(0.60, 0.50), (0.62, 0.52)]):
        _run(results, False, seed, vanilla)
        _run(results, True, seed, shared)
    _prior(results)
    text = _text(results)
    # sharing costs 0.10 IoU at 4 views on every object and seed; the paper's difference is negative too
    line = _line(text, "- parameter sharing − vanilla, IoU at 4 views:")
    assert "ours -0.10" in line and "(95% interval, 2 seeds × 20 paired objects)" in line and "**reproduced**" in line
    low, high = (float(x) for x in line.split("[")[1].split("]")[0].split(", "))
    assert -0.11 < low < high < -0.09
    assert "Seeds per setting: 2" in text and "**undecided**" in _line(text, "- parameter sharing − vanilla, IoU at 1 view:")
    _run(results, True, 0, 0.70)  # now sharing is ahead on seed 0 and behind on seed 1: the seeds disagree
    _run(results, True, 1, 0.50)
    changed = _text(results)
    assert "ours -0.010" in _line(changed, "- parameter sharing − vanilla, IoU at 4 views:")
    assert "**undecided**" in _line(changed, "- parameter sharing − vanilla, IoU at 4 views:")
    assert "above it at 4 views (0.6" in changed and "vs 0.450; +0.1" in changed  # against the category prior (0.45)
    assert "level with it at 1 view" not in changed and "above it at 1 view (0.500 vs 0.450; +0.050 [+0.050, +0.050])" in changed
    _prior(results, 0.5)
    assert "level with it at 1 view (0.500 vs 0.450; +0.000 [+0.000, +0.000])" in _text(results)  # the interval reads the file


def test_one_seed_covers_the_objects_only(tmp_path):
    results = tmp_path / "results"
    _run(results, False, 0, 0.60)
    _run(results, True, 0, 0.40)
    text = _text(results)
    assert "**reproduced**" in _line(text, "- parameter sharing − vanilla, IoU at 4 views:")
    assert "With one seed the intervals cover the test objects only" in text


def test_runs_without_per_object_metrics_get_no_verdict(tmp_path):
    results = tmp_path / "results"
    _run(results, False, 0, 0.60, per_object=False)
    _run(results, True, 0, 0.40)
    line = _line(_text(results), "- parameter sharing − vanilla, IoU at 4 views:")
    assert "no per-object metrics" in line and "**no interval**" in line
