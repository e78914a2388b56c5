"""What the discussion sets beside each verdict: the family's adjusted verdict, the half-width, P(A > B), the
threshold word (every tau and each model's own tau chosen on val) and the F-score over its ceiling."""

from __future__ import annotations

import numpy as np
import pytest

from lego.base import atomic
from lego.experiments import collect, discussion, measure, plan

OBJECTS = [("03001627", f"chair{i}", "chair") for i in range(12)] + [("02691156", f"plane{i}", "airplane")
                                                                     for i in range(8)]
CEILING = {"chair": 0.9, "airplane": 0.6}


def _run(results, shared: bool, seed: int, iou_at_4: dict[str, float], val_iou_at: dict | None,
         fscore_4: float = 0.3) -> None:
    """A finished weight_sharing run: at 4 views IoU iou_at_4[tau] (+- 0.01) at each tau, at 1 view 0.5 everywhere."""
    run = plan.run_identity("weight_sharing", PRESET="tiny", DATA_DIR="d", SEED=seed, EVAL_VIEWS="1,4",
                            MAX_STEPS=-1, SHARE_LAYERS=shared)
    noise = np.random.default_rng([seed, int(shared)]).normal(0, 0.01, len(OBJECTS))
    records = []
    for i, (t, m, c) in enumerate(OBJECTS):
        at = {tau: {"1": 0.5, "4": float(v + noise[i])} for tau, v in iou_at_4.items()}
        records.append({"taxonomy_id": t, "model_id": m, "category": c,
                        "iou": {k: at["0.3"][k] for k in ("1", "4")}, "fscore": {"1": 0.3, "4": fscore_4 * CEILING[c]},
                        "block_coverage": None, "iou_at": at, "fscore_ceiling": CEILING[c]})
    overall = {k: {"iou": float(np.mean([r["iou"][k] for r in records])),
                   "fscore": float(np.mean([r["fscore"][k] for r in records])), "n": len(OBJECTS)} for k in ("1", "4")}
    folder = results / "weight_sharing" / run["run_id"]
    atomic.write_bytes(folder / measure.PER_OBJECT_FILE, measure.per_object_csv(records))
    atomic.write_json(folder / "metrics.json",
                      {**run, "preset": "tiny", "seed": seed, "views": [1, 4], "overall": overall, "per_category": {},
                       "baselines": {}, "extra": {}, "threshold": 0.3, "val_iou_at": val_iou_at,
                       "finished": f"2026-01-0{seed + 1}"})


def _val(best: str) -> dict:
    """val_iou_at whose best tau (mean over view counts) is `best`."""
    return {t: {"1": 0.5 + 0.1 * (t == best), "4": 0.6 + 0.1 * (t == best)} for t in ("0.2", "0.3", "0.4", "0.5")}


def _table(results):
    return collect.build_table("weight_sharing", results, collect.load_paper(collect.PAPER_DIR), "tiny")


def _line(text: str, start: str) -> str:
    return next(line for line in text.splitlines() if line.startswith(start))


def test_a_verdict_that_flips_with_tau_is_fragile_and_each_models_own_tau_is_used(tmp_path):
    results = tmp_path / "results"
    for seed in (0, 1):
        _run(results, False, seed, {"0.2": 0.6, "0.3": 0.6, "0.4": 0.6, "0.5": 0.6}, _val("0.3"))
        _run(results, True, seed, {"0.2": 0.5, "0.3": 0.5, "0.4": 0.7, "0.5": 0.5}, _val("0.4"))
    text = discussion.markdown(_table(results))
    at4 = _line(text, "- parameter sharing − vanilla, IoU at 4 views:")
    assert "→ **reproduced**" in at4  # at the paper's 0.3: sharing costs 0.1, as in the paper
    assert "τ: **fragile** (τ=0.2: reproduced, τ=0.3: reproduced, τ=0.4: contradicted, τ=0.5: reproduced" in at4
    assert "τ chosen on val: contradicted" in at4  # sharing at its tau 0.4 (0.7) against vanilla at its 0.3 (0.6)
    assert "τ: **robust**" in _line(text, "- parameter sharing − vanilla, IoU at 1 view:")
    assert "1 change with τ (**fragile**)" in text


def test_the_val_tau_follows_the_val_split_not_the_test_split(tmp_path):
    results = tmp_path / "results"
    for seed in (0, 1):
        _run(results, False, seed, {"0.2": 0.6, "0.3": 0.6, "0.4": 0.6, "0.5": 0.6}, _val("0.3"))
        _run(results, True, seed, {"0.2": 0.5, "0.3": 0.5, "0.4": 0.7, "0.5": 0.5}, _val("0.2"))  # val prefers 0.2
    at4 = _line(discussion.markdown(_table(results)), "- parameter sharing − vanilla, IoU at 4 views:")
    assert "τ chosen on val: reproduced" in at4


def test_half_width_superiority_and_the_adjusted_verdict_stand_beside_the_verdict(tmp_path):
    results = tmp_path / "results"
    for seed in (0, 1):
        _run(results, False, seed, {"0.2": 0.6, "0.3": 0.6, "0.4": 0.6, "0.5": 0.6}, None)
        _run(results, True, seed, {"0.2": 0.5, "0.3": 0.5, "0.4": 0.5, "0.5": 0.5}, None)
    table = _table(results)
    comps = discussion.adjusted(discussion.comparisons(table))
    c = next(c for c in comps if c.metric == "iou" and c.views == 4)
    at4 = _line(discussion.markdown(table), "- parameter sharing − vanilla, IoU at 4 views:")
    assert f"half-width ±{(c.interval.high - c.interval.low) / 2:.3f}" in at4
    assert "Holm–Bonferroni: **reproduced**" in at4 and "P(parameter sharing > vanilla) = 0.00" in at4
    assert "τ chosen on val" not in at4  # no val_iou_at in the runs: no chosen tau
    family = discussion.family_of([table, table])  # the same claims twice: a family twice as large
    assert family.size == 2 * sum(x.adjusted_p is not None for x in comps)
    doubled = family.comparisons["weight_sharing"]
    assert all(b.adjusted_p >= a.adjusted_p for a, b in zip(comps, doubled) if a.adjusted_p is not None)
    assert f"over the family of all {family.size} comparisons" in discussion.markdown(table, family)


def test_fscore_is_also_given_over_its_ceiling(tmp_path):
    """Both settings score 30% of each object's ceiling at 4 views, the shared one 20%: F over the ceiling
    differs by -0.1 on every object, whatever the object's size."""
    results = tmp_path / "results"
    for seed in (0, 1):
        _run(results, False, seed, {"0.2": 0.6, "0.3": 0.6, "0.4": 0.6, "0.5": 0.6}, None, fscore_4=0.3)
        _run(results, True, seed, {"0.2": 0.6, "0.3": 0.6, "0.4": 0.6, "0.5": 0.6}, None, fscore_4=0.2)
    text = discussion.markdown(_table(results))
    at4 = _line(text, "- parameter sharing − vanilla, F-score at 4 views:")
    assert "F over its ceiling: -0.100 [-0.100, -0.100]" in at4
    assert "mean 0.780 over 20 objects, from 0.600 (airplane) to 0.900 (chair)" in text


def test_profiles_and_their_figure_come_from_the_per_object_files(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    from lego.experiments import distributions, figures

    results = tmp_path / "results"
    for seed in (0, 1):
        _run(results, False, seed, {"0.2": 0.6, "0.3": 0.6, "0.4": 0.6, "0.5": 0.6}, None)
        _run(results, True, seed, {"0.2": 0.5, "0.3": 0.5, "0.4": 0.5, "0.5": 0.5}, None)
    prof = discussion.profiles(_table(results), 4)
    assert set(prof) == {"vanilla", "parameter sharing"} and prof["vanilla"].shape == (2 * len(OBJECTS),)
    assert 0.57 < prof["vanilla"].mean() < 0.63
    fig = figures.profile_figure(prof, title="t")
    lines = {line.get_label(): line for line in fig.axes[0].get_lines()}
    assert list(lines["vanilla"].get_ydata()) == list(distributions.performance_profile(prof["vanilla"]))
    assert lines["vanilla"].get_ydata()[55] == 1.0 and lines["parameter sharing"].get_ydata()[55] == 0.0  # t = 0.55
    figures.save_png(fig, tmp_path / "profile.png")
    assert (tmp_path / "profile.png").stat().st_size > 1000


def test_collect_draws_each_tables_profile_and_links_it(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    results = tmp_path / "results"
    for seed in (0, 1):
        _run(results, False, seed, {"0.2": 0.6, "0.3": 0.6, "0.4": 0.6, "0.5": 0.6}, None)
        _run(results, True, seed, {"0.2": 0.5, "0.3": 0.5, "0.4": 0.5, "0.5": 0.5}, None)
    written = collect.collect(results, preset="tiny", only=["weight_sharing"])["weight_sharing"]
    assert written["png_profile"] == results / "figures" / "weight_sharing_profile.png" and written["png_profile"].is_file()
    assert "![performance profile](figures/weight_sharing_profile.png)" in written["md"].read_text()
    assert "Holm–Bonferroni over the family of all" in written["md"].read_text()


def _confirm(results, shared: bool, seed: int, iou_at_4: float) -> None:
    """The run's model scored on a confirmation set: at 4 views IoU iou_at_4 (+- 0.01), at 1 view 0.5."""
    from lego.experiments.outputs import CONFIRMATION_DONE, CONFIRMATION_FOLDER

    run = plan.run_identity("weight_sharing", PRESET="tiny", DATA_DIR="d", SEED=seed, EVAL_VIEWS="1,4",
                            MAX_STEPS=-1, SHARE_LAYERS=shared)
    noise = np.random.default_rng([seed, int(shared), 7]).normal(0, 0.01, len(OBJECTS))
    records = [{"taxonomy_id": t, "model_id": f"new-{m}", "category": c,
                "iou": {"1": 0.5, "4": float(iou_at_4 + noise[i])}, "fscore": {"1": 0.3, "4": 0.3},
                "block_coverage": None, "iou_at": {"0.3": {"1": 0.5, "4": float(iou_at_4 + noise[i])}},
                "fscore_ceiling": CEILING[c]} for i, (t, m, c) in enumerate(OBJECTS)]
    folder = results / "weight_sharing" / run["run_id"] / CONFIRMATION_FOLDER
    atomic.write_bytes(folder / measure.PER_OBJECT_FILE, measure.per_object_csv(records))
    atomic.write_json(folder / CONFIRMATION_DONE, {"views": [1, 4], "n_objects": len(OBJECTS)})


def test_the_confirmation_report_sets_each_verdict_and_mean_beside_the_development_splits(tmp_path):
    """Sharing costs 0.1 IoU at 4 views on the development split and nothing on the confirmation set: that verdict
    (and only that one: at 1 view both read 0.5 everywhere) is listed as changed, with both means."""
    import matplotlib

    matplotlib.use("Agg")
    results = tmp_path / "results"
    for seed in (0, 1):
        _run(results, False, seed, {"0.2": 0.6, "0.3": 0.6, "0.4": 0.6, "0.5": 0.6}, None)
        _run(results, True, seed, {"0.2": 0.5, "0.3": 0.5, "0.4": 0.5, "0.5": 0.5}, None)
        _confirm(results, False, seed, 0.6)
        _confirm(results, True, seed, 0.6)
    collect.collect(results, preset="tiny", only=["weight_sharing"], figures=False)
    dev_line = _line((results / "tables.md").read_text(), "- parameter sharing − vanilla, IoU at 4 views:")
    assert "→ **reproduced**" in dev_line
    text = (results / "confirmation.md").read_text()
    changed = _line(text, "| weight_sharing: parameter sharing − vanilla, IoU at 4 views |")
    assert changed.count("reproduced") == 2 and "undecided" in changed  # per claim and family, then undecided
    assert "| weight_sharing: parameter sharing − vanilla, IoU at 1 view |" not in text  # the same on both
    assert "Verdicts that differ between the two (1 of " in text
    vanilla = _line(text, "| weight_sharing | vanilla | 4 |")
    shared = _line(text, "| weight_sharing | parameter sharing | 4 |")

    def mean(line: str, column: int) -> float:
        return float(line.split("|")[column].split()[0])

    assert abs(mean(vanilla, 4) - 0.6) < 0.01 and abs(mean(vanilla, 5) - 0.6) < 0.01 and vanilla.endswith("(2) |")
    assert abs(mean(shared, 4) - 0.5) < 0.01 and abs(mean(shared, 5) - 0.6) < 0.01
    assert "## The verdicts, table by table" in text
    assert not (results / "figures").exists()  # figures=False
    collect.collect(results, preset="tiny", only=["weight_sharing"])
    assert (results / "figures" / "weight_sharing_profile_confirmation.png").stat().st_size > 1000
    assert "(figures/weight_sharing_profile_confirmation.png)" in (results / "confirmation.md").read_text()


def test_a_confirmation_set_scored_for_some_seeds_is_compared_on_those_seeds(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    results = tmp_path / "results"
    for seed in (0, 1):
        _run(results, False, seed, {"0.2": 0.6, "0.3": 0.6, "0.4": 0.6, "0.5": 0.6}, None)
        _run(results, True, seed, {"0.2": 0.5, "0.3": 0.5, "0.4": 0.5, "0.5": 0.5}, None)
    for shared in (False, True):
        _confirm(results, shared, 0, 0.6)  # seed 1 not (yet) scored on the confirmation set
    collect.collect(results, preset="tiny", only=["weight_sharing"], figures=False)
    assert "(95% interval, 2 seeds × 20 paired objects)" in (results / "tables.md").read_text()
    text = (results / "confirmation.md").read_text()
    assert "(95% interval, 1 seed × 20 paired objects)" in text and "Seeds per setting: 1." in text
    assert _line(text, "| weight_sharing | vanilla | 4 |").endswith("(1) |")


def test_runs_evaluated_before_the_threshold_columns_leave_the_threshold_word_out(tmp_path):
    """Seed 1's per-object files are of the former evaluation (no IoU at other thresholds, no F-score ceiling): the
    verdicts stand on both seeds, the τ word and F over its ceiling are left out instead of failing the collection."""
    import gzip
    import io

    import pandas as pd

    results = tmp_path / "results"
    for seed in (0, 1):
        _run(results, False, seed, {"0.2": 0.6, "0.3": 0.6, "0.4": 0.6, "0.5": 0.6}, None)
        _run(results, True, seed, {"0.2": 0.5, "0.3": 0.5, "0.4": 0.5, "0.5": 0.5}, None)
    for path in results.glob("weight_sharing/*seed1*/per_object.csv.gz"):
        frame = pd.read_csv(path, dtype={"taxonomy_id": str, "model_id": str})
        old = frame[["taxonomy_id", "model_id", "category", "views", "iou", "fscore", "block_coverage"]]
        path.write_bytes(gzip.compress(old.to_csv(index=False).encode(), mtime=0))
        assert "iou_tau0.2" not in pd.read_csv(io.BytesIO(path.read_bytes()), compression="gzip").columns
    at4 = _line(discussion.markdown(_table(results)), "- parameter sharing − vanilla, IoU at 4 views:")
    assert "(95% interval, 2 seeds × 20 paired objects)" in at4 and "→ **reproduced**" in at4
    assert "τ:" not in at4


def test_a_second_draw_of_the_training_data_is_pooled_into_the_confirmation_verdicts(tmp_path):
    """On draw 0 sharing costs 0.1 IoU at 4 views on the confirmation set; on draw 2 (results/tiny-synthetic-tiny-draw2,
    the same confirmation objects) it gains 0.02: each draw alone is decided, pooled the verdict is undecided and the
    draws carry the spread."""
    results = tmp_path / "results"
    draw2 = results / "tiny-synthetic-tiny-draw2"
    for seed in (0, 1):
        for folder, shared_iou in ((results, 0.5), (draw2, 0.62)):
            _run(folder, False, seed, {"0.2": 0.6, "0.3": 0.6, "0.4": 0.6, "0.5": 0.6}, None)
            _run(folder, True, seed, {"0.2": 0.6, "0.3": 0.6, "0.4": 0.6, "0.5": 0.6}, None)
            _confirm(folder, False, seed, 0.6)
            _confirm(folder, True, seed, shared_iou)
    collect.collect(results, preset="tiny", only=["weight_sharing"], figures=False)
    text = (results / "confirmation.md").read_text()
    pooled_section = text[text.index("## Pooled over draws of the training data"):text.index("## The verdicts, table")]
    assert "draw 0: `results/` (2 seeds), draw 2: `results/tiny-synthetic-tiny-draw2/` (2 seeds)" in pooled_section
    row = _line(pooled_section, "| weight_sharing: parameter sharing − vanilla, IoU at 4 views |").split("|")
    draw0, drawn2, pooled, verdict, sources = (row[i].strip() for i in (3, 4, 5, 6, 7))
    mean = {name: float(cell.split()[0]) for name, cell in (("draw 0", draw0), ("draw 2", drawn2), ("pooled", pooled))}
    assert abs(mean["draw 0"] + 0.1) < 0.01 and abs(mean["draw 2"] - 0.02) < 0.01
    assert mean["pooled"] == pytest.approx((mean["draw 0"] + mean["draw 2"]) / 2, abs=0.001)
    assert verdict == "undecided (undecided)"
    sd_draws, sd_seeds, sd_objects = (float(x) for x in sources.split(" / "))
    assert sd_draws > 5 * max(sd_seeds, sd_objects)
    assert _line(pooled_section, "| draw 0 alone (2 seeds) | 1 / 0 / 3 |")
    assert _line(pooled_section, "| draw 2 alone (2 seeds) | 0 / 1 / 3 |")  # the paper's cost, contradicted
    assert _line(pooled_section, "| pooled over the 2 draws | 0 / 0 / 4 | 0 / 0 / 4 |")
    collect.collect(draw2, preset="tiny", only=["weight_sharing"], figures=False)  # a draw's own sweep: no pooling
    assert "## Pooled over" not in (draw2 / "confirmation.md").read_text()
