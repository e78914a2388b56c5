"""Distributions, not only means: performance profiles and P(A > B) over paired objects.

    performance_profile       the share of (seed, object) scores above each threshold t: a curve per setting,
                              read like rliable's performance profiles (a curve above another everywhere is
                              better on every object quantile, not only on average)
    probability_of_superiority  P(A > B): the share of paired (seed, object) cells where setting A scores above
                              setting B, ties counted half; 0.5 means neither wins more often. Its interval
                              comes from the same stratified bootstrap as the mean difference's
                              (`lego.experiments.intervals`), applied to the win indicators.
"""

from __future__ import annotations

import numpy as np

from lego.experiments import intervals
from lego.experiments.intervals import Interval

PROFILE_THRESHOLDS = np.round(np.linspace(0.0, 1.0, 101), 2)  # IoU thresholds of a profile, every 0.01


def performance_profile(scores: np.ndarray, thresholds: np.ndarray = PROFILE_THRESHOLDS) -> np.ndarray:
    """scores (any shape: seeds x objects, or flat), thresholds (t,) -> the share of finite scores strictly
    above each threshold (t,). NaN scores (an object a seed did not measure) are left out; all NaN -> NaN."""
    values = np.asarray(scores, dtype=float).ravel()
    values = values[np.isfinite(values)]
    t = np.asarray(thresholds, dtype=float)
    if values.size == 0:
        return np.full(t.shape, np.nan)
    ordered = np.sort(values)
    return 1.0 - np.searchsorted(ordered, t, side="right") / values.size  # (t,)


def win_indicators(d: np.ndarray) -> np.ndarray:
    """d (seeds, objects) of A - B -> 1 where A > B, 0.5 where equal, 0 where A < B (same shape)."""
    d = np.asarray(d, dtype=float)
    return (d > 0) + 0.5 * (d == 0)


def probability_of_superiority(d: np.ndarray, strata: np.ndarray | None = None, **bootstrap) -> Interval | None:
    """d (seeds, objects) of A - B on paired cells -> P(A > B) as an Interval (mean = the share of wins, ties
    half; low/high its stratified-bootstrap interval; p_value that of P = 0.5). With strata None the mean only
    (low = high = mean). None when d is empty. `bootstrap`: n, level, seed of `intervals.stratified_bootstrap`."""
    d = np.asarray(d, dtype=float)
    if d.size == 0:
        return None
    wins = win_indicators(d)  # (seeds, objects)
    if strata is None:
        p = float(wins.mean())
        return Interval(p, p, p, d.shape[1], d.shape[0])
    centred = intervals.stratified_bootstrap(wins - 0.5, strata, **bootstrap)  # the interval of P - 1/2
    return Interval(centred.mean + 0.5, centred.low + 0.5, centred.high + 0.5, centred.n_objects, centred.n_seeds,
                    centred.p_value)
