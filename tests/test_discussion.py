"""The ablation discussions are written from the numbers: change a metric in a run folder and the text changes."""

from __future__ import annotations

from lego.experiments import ablations, collect, discussion, plan
from lego.base import atomic
from lego.experiments.discussion import Comparison


def _run(results, value, seed: int, iou4: float) -> None:
    abl = ablations.ABLATIONS["weight_sharing"]
    run = plan.run_identity("weight_sharing", PRESET="tiny", DATA_DIR="d", SEED=seed, EVAL_VIEWS="1,4",
                                 MAX_STEPS=-1, SHARE_LAYERS=value)
    overall = {"1": {"iou": 0.5, "fscore": 0.3, "n": 4}, "4": {"iou": iou4, "fscore": 0.3, "n": 4}}
    base = {"category_mean": {"best_train": {"threshold": 0.3, "iou": 0.45, "fscore": 0.2, "per_category": {}}}}
    atomic.write_json(results / "weight_sharing" / run["run_id"] / "metrics.json",
                      {**run, "preset": "tiny", "seed": seed, "views": [1, 4], "overall": overall, "per_category": {},
                       "baselines": base, "extra": {}, "threshold": 0.3, "finished": f"2026-01-0{seed + 1}"})
    assert abl.param == "SHARE_LAYERS"


def _text(results) -> str:
    table = collect.build_table("weight_sharing", results, collect.load_paper(collect.PAPER_DIR), "tiny")
    return discussion.markdown(table)


def test_the_text_follows_the_metrics(tmp_path):
    results = tmp_path / "results"
    for seed, (vanilla, shared) in enumerate([(0.60, 0.50), (0.62, 0.52)]):
        _run(results, False, seed, vanilla)
        _run(results, True, seed, shared)
    text = _text(results)
    # sharing costs 0.10 IoU at 4 views, well beyond a 0.014 spread; the paper's difference is negative too
    assert "parameter sharing − vanilla, IoU at 4 views: ours -0.100" in text
    assert "**reproduces**" in text and "Seeds per setting: 2" in text
    _run(results, True, 0, 0.70)  # now sharing is ahead on seed 0 and behind on seed 1: the spread swamps it
    _run(results, True, 1, 0.50)
    changed = _text(results)
    assert changed != text and "IoU at 4 views: ours -0.010" in changed and "**within the spread**" in changed
    assert "above it at 4 views" in changed  # against the category prior (0.45)


def test_verdicts():
    def c(ours, spread, paper):
        return Comparison("a", "b", "iou", 4, ours, spread, paper).verdict

    assert c(0.05, 0.01, 0.03) == "reproduces"
    assert c(-0.05, 0.01, 0.03) == "does not reproduce"
    assert c(0.005, 0.01, 0.03) == "within the spread"
    assert c(0.05, None, 0.03) == "one seed"
    assert c(0.05, 0.01, 0.001) == "the paper shows no difference"


def test_one_seed_is_never_called_a_finding(tmp_path):
    results = tmp_path / "results"
    _run(results, False, 0, 0.60)
    _run(results, True, 0, 0.40)
    text = _text(results)
    assert "**one seed**" in text and "reproduces" not in text.replace("Of ", "")
