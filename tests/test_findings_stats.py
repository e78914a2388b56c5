"""The statistics behind findings a reviewer accepts: multiplicity control, bootstrap p-values, half-widths,
P(A > B), performance profiles and the threshold-robustness words, each on inputs with a known answer."""

from __future__ import annotations

import numpy as np
import pytest

from lego.experiments import distributions, intervals, multiplicity, robustness
from lego.experiments.intervals import Interval

# ----------------------------------------------------------------------------- Holm and Benjamini–Hochberg

# The textbook example (Holm 1979 as worked in e.g. Wright 1992, "Adjusted p-values for simultaneous inference"):
P = [0.01, 0.04, 0.03, 0.005]


def test_holm_on_textbook_p_values():
    # sorted 0.005, 0.01, 0.03, 0.04 times 4, 3, 2, 1 -> 0.02, 0.03, 0.06, 0.04 -> running max 0.02, 0.03, 0.06, 0.06
    assert multiplicity.holm(P) == pytest.approx([0.03, 0.06, 0.06, 0.02])
    kept = multiplicity.holm(P) <= 0.05
    assert kept.tolist() == [True, False, False, True]  # Bonferroni (0.0125) would keep the same two here


def test_holm_is_uniformly_more_powerful_than_bonferroni():
    rng = np.random.default_rng(0)
    p = rng.uniform(0, 0.1, size=30)
    assert np.all(multiplicity.holm(p) <= np.minimum(1, p * len(p)) + 1e-12)
    assert np.all(multiplicity.holm(p) >= p)


def test_benjamini_hochberg_on_textbook_p_values():
    # sorted 0.005, 0.01, 0.03, 0.04 times 4/1, 4/2, 4/3, 4/4 -> 0.02, 0.02, 0.04, 0.04 (already monotone)
    assert multiplicity.benjamini_hochberg(P) == pytest.approx([0.02, 0.04, 0.04, 0.02])
    assert (multiplicity.benjamini_hochberg(P) <= 0.05).all()  # BH keeps all four where Holm keeps two


def test_benjamini_hochberg_steps_down_from_the_largest():
    # 0.01*3/1 = 0.03, 0.02*3/2 = 0.03, 0.9 -> a later smaller value pulls an earlier one down
    assert multiplicity.benjamini_hochberg([0.02, 0.9, 0.01]) == pytest.approx([0.03, 0.9, 0.03])
    assert multiplicity.benjamini_hochberg([0.04, 0.041]) == pytest.approx([0.041, 0.041])


def test_adjustment_refuses_what_is_not_a_p_value():
    with pytest.raises(ValueError, match="1.5"):
        multiplicity.holm([0.1, 1.5])
    with pytest.raises(ValueError, match="bonferroni"):
        multiplicity.adjust([0.1], "bonferroni")
    assert multiplicity.adjust([], "holm").size == 0


def test_adjusted_verdict_demotes_a_finding_the_family_does_not_keep():
    assert multiplicity.adjusted_verdict("reproduced", 0.01) == "reproduced"
    assert multiplicity.adjusted_verdict("reproduced", 0.2) == "undecided"
    assert multiplicity.adjusted_verdict("contradicted", 0.06) == "undecided"
    assert multiplicity.adjusted_verdict("undecided", 0.001) == "undecided"  # never promoted
    assert multiplicity.adjusted_verdict("no interval", None) == "no interval"


def test_the_bootstrap_can_resolve_holm_for_the_family_size():
    assert multiplicity.resolvable(60, intervals.N_BOOTSTRAP)  # 2/4001 = 0.0005 <= 0.05/60 = 0.00083
    assert not multiplicity.resolvable(60, 1000)  # 2/1001 = 0.002 > 0.00083


# ----------------------------------------------------------------------------- p-values and half-widths


def test_p_value_counts_the_replicates_beyond_zero():
    reps = np.array([-0.1] * 10 + [0.1] * 90)  # 10 of 100 at or below zero
    assert intervals.bootstrap_p_value(reps) == pytest.approx(2 * 11 / 101)
    assert intervals.bootstrap_p_value(np.full(4000, 0.3)) == pytest.approx(2 / 4001)  # never zero
    assert intervals.bootstrap_p_value(np.zeros(10)) == 1.0


def test_p_value_agrees_with_the_interval_it_shares_replicates_with():
    rng = np.random.default_rng(3)
    strata = np.array(["a"] * 50 + ["b"] * 50)
    agree = 0
    for shift in np.linspace(-0.03, 0.03, 13):
        i = intervals.stratified_bootstrap(shift + rng.normal(0, 0.1, size=(3, 100)), strata, n=2000)
        agree += i.excludes_zero() == (i.p_value < 0.05)
    assert agree >= 12  # equal up to the quantiles' interpolation at the very edge


def test_the_intervals_are_those_of_the_replicates_alone():
    """Adding the p-value changed no interval: the replicates are drawn exactly as before."""
    rng = np.random.default_rng(4)
    d, strata = rng.normal(0.01, 0.1, size=(3, 60)), np.array(["a"] * 25 + ["b"] * 35)
    reps = intervals.bootstrap_replicates(d, strata, n=1000, seed=7)
    i = intervals.stratified_bootstrap(d, strata, n=1000, seed=7)
    assert (i.low, i.high) == pytest.approx(tuple(np.quantile(reps, [0.025, 0.975])), abs=1e-12)


def test_half_width_and_the_difference_detected_at_80_percent():
    i = Interval(0.01, -0.01, 0.03, 100, 3)
    assert i.half_width == pytest.approx(0.02)
    assert i.detectable(0.5) == pytest.approx(0.02)  # power 1/2: the half-width itself
    assert i.detectable(0.8) == pytest.approx(0.02 * (1.959964 + 0.841621) / 1.959964, rel=1e-5)


# ----------------------------------------------------------------------------- P(A > B) and profiles


def test_probability_of_superiority_on_constructed_pairs():
    d = np.array([[0.1, 0.2, -0.1, 0.0]])  # A wins 2, loses 1, ties 1 -> (2 + 0.5) / 4
    assert distributions.probability_of_superiority(d).mean == pytest.approx(0.625)
    d = np.array([[0.1, -0.3], [0.2, 0.0]])  # over seeds too: wins 2, loss 1, tie 1
    assert distributions.probability_of_superiority(d).mean == pytest.approx(0.625)
    assert distributions.probability_of_superiority(np.zeros((0, 0))) is None


def test_probability_of_superiority_sees_what_a_mean_hides():
    """A wins 90 of 100 objects by 0.01 and loses 10 by 0.2: the mean difference is negative, P(A > B) is 0.9."""
    d = np.array([[0.01] * 90 + [-0.2] * 10])
    strata = np.array(["a"] * 100)
    assert d.mean() < 0
    p = distributions.probability_of_superiority(d, strata, n=1000)
    assert p.mean == pytest.approx(0.9) and 0.8 < p.low < 0.9 < p.high < 1.0 and p.p_value < 0.01


def test_performance_profile_shares_above_each_threshold():
    scores = np.array([[0.1, 0.5, 0.5, 0.9], [np.nan, 0.2, 0.6, 1.0]])  # 7 finite values
    shares = distributions.performance_profile(scores, np.array([0.0, 0.5, 0.9, 1.0]))
    assert shares == pytest.approx([7 / 7, 3 / 7, 1 / 7, 0.0])  # strictly above: 0.5 itself is not above 0.5
    assert np.all(np.diff(distributions.performance_profile(scores)) <= 0)  # never rises
    assert np.isnan(distributions.performance_profile(np.array([np.nan]), np.array([0.5]))).all()


# ----------------------------------------------------------------------------- threshold and ceiling


def test_threshold_word():
    assert robustness.threshold_word({0.2: "reproduced", 0.3: "reproduced", 0.4: "reproduced"}) == "robust"
    assert robustness.threshold_word({0.2: "reproduced", 0.3: "reproduced", 0.4: "undecided"}) == "fragile"
    assert robustness.threshold_word({0.3: "reproduced"}) is None
    assert robustness.THRESHOLDS == (0.2, 0.3, 0.4, 0.5)
    assert robustness.iou_column(0.4) == "iou_tau0.4"


def test_chosen_threshold_is_the_best_on_val_with_ties_near_the_papers():
    assert robustness.chosen_threshold({0.2: 0.50, 0.3: 0.55, 0.4: 0.58, 0.5: 0.52}) == 0.4
    assert robustness.chosen_threshold({0.2: 0.55, 0.4: 0.55}) == 0.2  # equally near 0.3: the lower
    assert robustness.chosen_threshold({0.2: 0.55, 0.3: 0.55, 0.5: 0.55}) == 0.3
    assert robustness.chosen_threshold({0.2: float("nan"), 0.5: 0.1}) == 0.5
    with pytest.raises(ValueError):
        robustness.chosen_threshold({0.2: float("nan")})


def test_relative_fscore():
    assert robustness.relative_fscore(0.3, 0.6) == pytest.approx(0.5)
    assert np.isnan(robustness.relative_fscore(0.3, 0.0)) and np.isnan(robustness.relative_fscore(0.3, None))


def test_spread_sources_names_where_the_spread_comes_from():
    rng = np.random.default_rng(5)
    strata = np.array(["a"] * 100)
    seeds_differ = np.array([[0.05], [-0.05], [0.0]]) + rng.normal(0, 0.001, size=(3, 100))  # objects agree
    s = intervals.spread_sources(seeds_differ, strata, n=2000)
    assert s["seeds"] > 100 * s["objects"] and s["total"] == pytest.approx(s["seeds"] + s["objects"], rel=0.15)
    objects_differ = np.tile(rng.normal(0, 0.1, size=100), (3, 1))  # every seed the same per-object differences
    s = intervals.spread_sources(objects_differ, strata, n=2000)
    assert s["seeds"] == pytest.approx(0.0, abs=1e-15) and s["objects"] > 0
    # the default replicates are unchanged by the option: the same draws as before it existed
    d = rng.normal(0, 0.1, size=(3, 100))
    assert np.array_equal(intervals.bootstrap_replicates(d, strata, n=50),
                          intervals.bootstrap_replicates(d, strata, n=50, resample=intervals.SOURCES))


def test_pooled_over_one_draw_is_the_stratified_bootstrap_itself():
    from lego.experiments import draws

    rng = np.random.default_rng(11)
    d = rng.normal(0.01, 0.05, size=(3, 60))
    strata = np.array(["a"] * 25 + ["b"] * 35)
    one = intervals.stratified_bootstrap(d, strata, n=500)
    pooled = draws.pooled_interval(d, strata, np.zeros(3, dtype=int), n=500)
    assert (pooled.mean, pooled.low, pooled.high, pooled.p_value) == pytest.approx(
        (one.mean, one.low, one.high, one.p_value), abs=1e-12)


def test_pooling_weighs_each_draw_alike_and_keeps_only_what_every_draw_shows():
    """Draw 0 (3 seeds) shows +0.05, draw 2 (1 seed) -0.05, objects and seeds agree within a draw: each draw alone
    excludes zero, pooled they cancel, the interval spans both draws' means and the draws carry the spread."""
    from lego.experiments import draws

    rng = np.random.default_rng(3)
    strata = np.array(["a"] * 40 + ["b"] * 40)
    d = np.vstack([np.full((3, 80), 0.05), np.full((1, 80), -0.05)]) + rng.normal(0, 0.002, size=(4, 80))
    draw_of = np.array([0, 0, 0, 2])
    assert draws.pooled_mean(d, draw_of) == pytest.approx(0.0, abs=1e-3)  # not the cell mean, +0.025
    for draw in (0, 2):
        assert intervals.stratified_bootstrap(d[draw_of == draw], strata, n=500).excludes_zero()
    pooled = draws.pooled_interval(d, strata, draw_of, n=2000)
    assert not pooled.excludes_zero() and pooled.low < -0.045 and pooled.high > 0.045
    assert intervals.verdict(pooled, 0.05) == "undecided"
    s = draws.spread(d, strata, draw_of, n=2000)
    assert s["draws"] > 20 * max(s["seeds"], s["objects"]) and s["total"] >= s["draws"] * 0.9
    agree = np.vstack([np.full((3, 80), 0.05), np.full((1, 80), 0.05)]) + rng.normal(0, 0.002, size=(4, 80))
    assert intervals.verdict(draws.pooled_interval(agree, strata, draw_of, n=2000), 0.05) == "reproduced"


def test_draw_folders_are_the_sweeps_of_other_dataset_seeds(tmp_path):
    from lego.experiments import draws

    results = tmp_path / "results"
    for name in ("small-synthetic-small-draw2", "small-synthetic-small-draw5", "tiny-synthetic-tiny-draw3",
                 "small-synthetic-small-draw7", "small-synthetic-small"):
        (results / name / "query_count").mkdir(parents=True)
    for name in ("small-synthetic-small-draw2", "small-synthetic-small-draw5", "tiny-synthetic-tiny-draw3"):
        (results / name / "query_count" / "q12-seed0").mkdir()
        (results / name / "query_count" / "q12-seed0" / "metrics.json").write_text("{}")
    assert draws.draw_folders(results, "small") == {0: results, 2: results / "small-synthetic-small-draw2",
                                                    5: results / "small-synthetic-small-draw5"}  # draw7: no runs
    assert set(draws.draw_folders(results, None)) == {0, 2, 3, 5}
