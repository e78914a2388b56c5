"""The paired, stratified bootstrap behind every verdict (`lego.experiments.intervals`)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from lego.experiments import intervals
from lego.experiments.intervals import Interval, paired_differences, stratified_bootstrap, verdict


def test_a_constant_difference_has_a_zero_width_interval():
    d = np.full((3, 50), 0.02)
    i = stratified_bootstrap(d, np.array(["a"] * 20 + ["b"] * 30), n=500)
    assert i.mean == pytest.approx(0.02) and i.low == pytest.approx(0.02) and i.high == pytest.approx(0.02)
    assert (i.n_seeds, i.n_objects) == (3, 50)


def test_objects_are_resampled_within_their_category():
    """+1 on the 100 objects of one category, 0 on the 300 of another: a replicate that kept each
    category's count always gives 0.25; resampling across categories would not."""
    d = np.concatenate([np.ones(100), np.zeros(300)])[None, :]
    i = stratified_bootstrap(d, np.array(["a"] * 100 + ["b"] * 300), n=500)
    assert i.low == pytest.approx(0.25) and i.high == pytest.approx(0.25)
    pooled = stratified_bootstrap(d, np.array(["all"] * 400), n=500)
    assert pooled.high - pooled.low > 0.05


def test_seeds_are_resampled():
    """Objects agree within a seed, the seeds disagree (+1, -1, 0): only the seed draw moves the mean."""
    d = np.repeat(np.array([[1.0], [-1.0], [0.0]]), 40, axis=1)
    i = stratified_bootstrap(d, np.array(["a"] * 40), n=2000)
    assert i.mean == pytest.approx(0.0) and i.low < -0.3 and i.high > 0.3


def test_the_interval_covers_the_true_difference_about_95_percent_of_the_time():
    rng = np.random.default_rng(1)
    strata = np.array(["a"] * 60 + ["b"] * 140)
    hits = 0
    trials = 200
    for t in range(trials):
        d = 0.01 + rng.normal(0, 0.1, size=(3, 200))  # the true mean difference is 0.01
        i = stratified_bootstrap(d, strata, n=400, seed=t)
        hits += i.low <= 0.01 <= i.high
    assert 0.88 <= hits / trials <= 0.99


def frame(values: dict[str, float], views: int = 4, category: str = "chair") -> pd.DataFrame:
    return pd.DataFrame([{"taxonomy_id": "03001627", "model_id": m, "category": category, "views": views,
                          "iou": v, "fscore": v / 2, "block_coverage": None} for m, v in values.items()])


def test_pairs_by_object_and_by_seed():
    a = {0: frame({"x": 0.6, "y": 0.5, "z": 0.9}), 1: frame({"y": 0.7, "x": 0.8})}
    b = {0: frame({"y": 0.4, "x": 0.5}), 1: frame({"x": 0.6, "y": 0.6}), 2: frame({"x": 0.0, "y": 0.0})}
    d, strata = paired_differences(a, b, "iou", 4)
    assert d.shape == (2, 2)  # seeds 0 and 1 (2 is the reference's alone); objects x and y (z has no pair)
    assert sorted(d.ravel().round(6)) == pytest.approx([0.1, 0.1, 0.1, 0.2])
    assert list(strata) == ["chair", "chair"]
    assert paired_differences({0: frame({"x": 1.0}, views=1)}, {0: frame({"x": 0.0}, views=1)}, "iou", 4)[0].size == 0


def test_verdict_words():
    up, down, across = Interval(0.02, 0.01, 0.03, 10, 3), Interval(-0.02, -0.03, -0.01, 10, 3), Interval(0.0, -0.01, 0.01, 10, 3)
    assert verdict(up, 0.03) == "reproduced" and verdict(down, -0.01) == "reproduced"
    assert verdict(up, -0.03) == "contradicted" and verdict(down, 0.02) == "contradicted"
    assert verdict(up, 0.001) == "contradicted"  # the paper shows no difference, we see one
    assert verdict(across, 0.05) == verdict(across, -0.05) == verdict(across, None) == "undecided"
    assert verdict(up, None) == "a difference the paper does not report"
    assert set(intervals.WORDS) == {"reproduced", "contradicted", "undecided"}


def _object_weights_by_add_at(rng, strata, n):
    """The replicate weights as they were first written (np.add.at over each stratum's draws): the reference the
    faster counting must equal draw for draw, so that every committed interval stays the same."""
    weights = np.zeros((n, len(strata)))
    rows = np.arange(n)[:, None]
    for value in np.unique(strata):
        members = np.flatnonzero(strata == value)
        draws = members[rng.integers(0, len(members), size=(n, len(members)))]
        np.add.at(weights, (rows, draws), 1.0)
    return weights


@pytest.mark.parametrize("order", ["by-category", "shuffled"])
def test_object_weights_count_the_draws_of_np_add_at_exactly(order):
    strata = np.array(["chair"] * 7 + ["lamp"] * 1 + ["car"] * 12 + ["sofa"] * 5, dtype=object)
    if order == "shuffled":  # members not contiguous: the counts go to scattered columns
        strata = np.random.default_rng(3).permutation(strata)
    ours = intervals.object_weights(np.random.default_rng(7), strata, 300)
    reference = _object_weights_by_add_at(np.random.default_rng(7), strata, 300)
    assert np.array_equal(ours, reference)
    assert (ours.sum(axis=1) == len(strata)).all()  # every replicate draws as many objects as there are
