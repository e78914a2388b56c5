"""95% confidence intervals of the difference between two settings, from their per-object metrics.

The difference of a setting and the reference at v views is the mean, over the seeds both have and the
test objects, of (setting - reference) on the same object and the same seed: a paired comparison, which
removes the object-to-object variation that both settings share. Its interval is a stratified bootstrap
(percentile, 95%): each replicate draws the seeds with replacement and, within each category, that
category's objects with replacement, so every replicate keeps the test split's mix of categories. With one
seed the interval covers the sampling of objects only (seed-to-seed variation is not measured).

Neither `scipy.stats.bootstrap` (no strata) nor rliable's stratified bootstrap (runs resampled within
tasks, not objects within categories together with seeds) computes this statistic, so it is written out
here (`stratified_bootstrap`, vectorised: one weight matrix per replicate set).

A claim of the paper (a difference with a sign) is then
    reproduced     the interval excludes zero, with the paper's sign
    contradicted   the interval excludes zero, with the other sign (or the paper shows no difference)
    undecided      the interval includes zero
and where the paper has no number, an interval that excludes zero is "a difference the paper does not report".

The same replicates give each interval its two-sided bootstrap p-value (`bootstrap_p_value`: twice the smaller
share of replicates on either side of zero, the smallest level at which a percentile interval excludes zero), which
`lego.experiments.multiplicity` adjusts over a family of claims, and its half-width (`Interval.half_width`, the
difference this design tells from zero about half the time; `Interval.detectable` at a higher power).
"""

from __future__ import annotations

from dataclasses import dataclass
from statistics import NormalDist
from typing import Mapping

import numpy as np

N_BOOTSTRAP = 4000  # replicates; the interval's ends move by < 0.001 IoU between bootstrap seeds at this count
LEVEL = 0.95
BOOTSTRAP_SEED = 0  # the same runs give the same intervals
PAPER_TIE = 0.005  # a paper difference below this is "no difference" (the paper prints 3 decimals)
WORDS = ("reproduced", "contradicted", "undecided")


@dataclass(frozen=True)
class Interval:
    mean: float  # the paired mean difference
    low: float
    high: float
    n_objects: int
    n_seeds: int
    p_value: float | None = None  # two-sided bootstrap p-value of "no difference" (`bootstrap_p_value`)

    def excludes_zero(self) -> bool:
        return self.low > 0 or self.high < 0

    @property
    def half_width(self) -> float:
        """Half the interval's width: a true difference of this size excludes zero about half the time."""
        return (self.high - self.low) / 2

    def detectable(self, power: float = 0.8, level: float = LEVEL) -> float:
        """The true difference this design tells from zero with probability `power` (normal approximation:
        the half-width times (z_{level} + z_{power}) / z_{level}; 0.8 -> 1.43 half-widths at 95%)."""
        z = NormalDist().inv_cdf
        z_level = z(1 - (1 - level) / 2)
        return self.half_width * (z_level + z(power)) / z_level

    def text(self, digits: int = 3) -> str:
        return f"{self.mean:+.{digits}f} [{self.low:+.{digits}f}, {self.high:+.{digits}f}]"


def paired_differences(setting: Mapping[int, "pd.DataFrame"], reference: Mapping[int, "pd.DataFrame"],  # noqa: F821
                       metric: str, views: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-object frames by seed (`lego.experiments.measure.read_per_object`) of two settings ->
    (d (seeds, objects) of setting - reference, the category of each object (objects,)).

    Seeds are those both settings have; objects those both measured at `views` with a finite value in
    every one of those seeds. Empty arrays when nothing pairs."""
    seeds = sorted(set(setting) & set(reference))
    columns = []
    for s in seeds:
        a, b = (f[f["views"] == views].set_index(["taxonomy_id", "model_id"]) for f in (setting[s], reference[s]))
        columns.append((a[metric] - b[metric]).rename(s))
    if not columns:
        return np.zeros((0, 0)), np.zeros(0, dtype=object)
    import pandas as pd

    d = pd.concat(columns, axis=1, join="inner").dropna()  # (objects, seeds)
    first = setting[seeds[0]]
    category = (first[first["views"] == views].set_index(["taxonomy_id", "model_id"])["category"]).reindex(d.index)
    return d.to_numpy().T, category.to_numpy()


SOURCES = ("seeds", "objects")  # what a replicate resamples


def bootstrap_replicates(d: np.ndarray, strata: np.ndarray, *, n: int = N_BOOTSTRAP,
                         seed: int = BOOTSTRAP_SEED, resample: tuple[str, ...] = SOURCES) -> np.ndarray:
    """d (seeds, objects), strata (objects,) -> the mean of d in each of n replicates (n,), each drawing the
    seeds with replacement and, within each stratum, the objects (module docstring); a source left out of
    `resample` is kept as it is (`spread_sources`). d must not be empty."""
    n_seeds, n_objects = d.shape
    rng = np.random.default_rng(seed)
    weights = object_weights(rng, strata, n, resample=resample)  # (replicates, objects)
    per_seed = weights @ d.T / n_objects  # (replicates, seeds): each seed's object mean in each replicate
    seed_draws = (rng.integers(0, n_seeds, size=(n, n_seeds)) if "seeds" in resample
                  else np.broadcast_to(np.arange(n_seeds), (n, n_seeds)))  # (replicates, seeds)
    return np.take_along_axis(per_seed, seed_draws, axis=1).mean(axis=1)  # (replicates,)


def object_weights(rng: np.random.Generator, strata: np.ndarray, n: int, *,
                   resample: tuple[str, ...] = SOURCES) -> np.ndarray:
    """strata (objects,) -> (n, objects) how often each object is drawn in each of n replicates, the objects of each
    stratum drawn with replacement from that stratum; all ones when "objects" is not in `resample`."""
    n_objects = len(strata)
    if "objects" not in resample:
        return np.ones((n, n_objects))
    weights = np.zeros((n, n_objects))  # (replicates, objects)
    for value in np.unique(strata):
        members = np.flatnonzero(strata == value)
        k = len(members)
        draws = rng.integers(0, k, size=(n, k))  # (replicates, k): the member each draw takes
        cells = (np.arange(n)[:, None] * k + draws).ravel()  # (replicates * k,): replicate-major cell of each draw
        contiguous = members[-1] - members[0] + 1 == k  # objects come sorted by category: a slice is 10x faster
        columns = slice(members[0], members[-1] + 1) if contiguous else members
        weights[:, columns] = np.bincount(cells, minlength=n * k).reshape(n, k)  # counts (np.add.at's, 10x faster)
    return weights


def spread_sources(d: np.ndarray, strata: np.ndarray, *, n: int = N_BOOTSTRAP, seed: int = BOOTSTRAP_SEED
                   ) -> dict[str, float]:
    """How much of the interval's spread each source contributes: the variance of the replicates when only the
    seeds are resampled, when only the objects are, and when both are ("total"). {"seeds", "objects", "total"}.
    The total exceeds the sum of the two: a replicate that draws a seed twice averages each object over fewer
    distinct seeds. The source with the larger share is the one more of would narrow the interval. Draws of the
    training data are a third source (`lego.experiments.draws.spread`)."""
    out = {source: float(np.var(bootstrap_replicates(d, strata, n=n, seed=seed, resample=(source,))))
           for source in SOURCES}
    out["total"] = float(np.var(bootstrap_replicates(d, strata, n=n, seed=seed)))
    return out


def bootstrap_p_value(replicates: np.ndarray) -> float:
    """Two-sided p-value of "no difference" from the replicates of the mean difference (n,): twice the smaller
    share of replicates at or beyond zero on either side, with the +1 of a Monte-Carlo p-value (never 0: its
    least value is 2 / (n + 1), 0.0005 at N_BOOTSTRAP), capped at 1. A percentile interval at level 1 - p
    just reaches zero, so p < 0.05 where the 95% interval excludes zero (up to the quantiles' interpolation)."""
    n = len(replicates)
    tail = min(int(np.sum(replicates <= 0)), int(np.sum(replicates >= 0)))
    return float(min(1.0, 2 * (tail + 1) / (n + 1)))


def stratified_bootstrap(d: np.ndarray, strata: np.ndarray, *, n: int = N_BOOTSTRAP, level: float = LEVEL,
                         seed: int = BOOTSTRAP_SEED) -> Interval | None:
    """d (seeds, objects), strata (objects,) -> the mean of d, its percentile interval and its bootstrap
    p-value, from one set of replicates (`bootstrap_replicates`). None when d is empty."""
    n_seeds, n_objects = d.shape
    if n_seeds == 0 or n_objects == 0:
        return None
    stats = bootstrap_replicates(d, strata, n=n, seed=seed)  # (replicates,)
    alpha = (1 - level) / 2
    low, high = np.quantile(stats, [alpha, 1 - alpha])
    return Interval(float(d.mean()), float(low), float(high), n_objects, n_seeds, bootstrap_p_value(stats))


def verdict(interval: Interval, paper: float | None) -> str:
    """One of WORDS for our interval against the paper's difference (None: the paper has no number; the
    interval alone decides between a difference and undecided)."""
    if not interval.excludes_zero():
        return "undecided"
    if paper is None:
        return "a difference the paper does not report"
    if abs(paper) < PAPER_TIE:
        return "contradicted"
    return "reproduced" if (interval.mean > 0) == (paper > 0) else "contradicted"
