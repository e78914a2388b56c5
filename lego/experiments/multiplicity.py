"""Control for the number of claims: one family of p-values, adjusted together.

Each comparison of `lego.experiments.discussion` carries a two-sided bootstrap p-value
(`lego.experiments.intervals.bootstrap_p_value`, from the same replicates as its interval). Judged one by
one at 95%, a family of m claims of which none is true still gives about 0.05 m findings. Two adjustments:

    holm                 Holm–Bonferroni (1979): controls the family-wise error rate, the chance of even one
                         false finding in the family, at alpha, whatever the dependence between the claims.
    benjamini_hochberg   Benjamini–Hochberg (1995): controls the false discovery rate, the expected share of
                         false findings among the findings, at alpha (for independent or positively dependent
                         p-values).

Both return adjusted p-values (a claim is kept where its adjusted p-value is <= alpha), so a table can print
them beside the raw ones. `adjusted_verdict` turns a per-claim word into the family's: a finding whose adjusted
p-value is above alpha becomes "undecided".

The least bootstrap p-value is 2 / (N_BOOTSTRAP + 1); Holm's strictest bound is alpha / m. `resolvable` says
whether the replicates can reach it at all (4000 replicates: up to m = 100 claims at alpha = 0.05).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

ALPHA = 0.05  # the family's error rate (Holm: family-wise; Benjamini–Hochberg: false discovery)
METHODS = ("holm", "benjamini-hochberg")
METHOD_LABELS = {"holm": "Holm–Bonferroni", "benjamini-hochberg": "Benjamini–Hochberg"}
UNDECIDED = "undecided"
FINDINGS = ("reproduced", "contradicted", "a difference the paper does not report")  # words that claim a difference


def _as_p(p_values: Sequence[float]) -> np.ndarray:
    p = np.asarray(p_values, dtype=float)
    if p.ndim != 1:
        raise ValueError(f"p-values: expected a flat sequence, got shape {p.shape}")
    if np.any(~np.isfinite(p)) or np.any((p < 0) | (p > 1)):
        bad = p[~np.isfinite(p) | (p < 0) | (p > 1)][0]
        raise ValueError(f"p-value {bad}: expected a number in [0, 1]")
    return p


def holm(p_values: Sequence[float]) -> np.ndarray:
    """Holm–Bonferroni adjusted p-values (m,), in the input's order: the i-th smallest p is multiplied by
    (m - i + 1), made non-decreasing in that order, capped at 1."""
    p = _as_p(p_values)
    m = len(p)
    order = np.argsort(p, kind="stable")
    stepped = np.maximum.accumulate(p[order] * (m - np.arange(m)))  # (m,) in ascending order of p
    out = np.empty(m)
    out[order] = np.minimum(stepped, 1.0)
    return out


def benjamini_hochberg(p_values: Sequence[float]) -> np.ndarray:
    """Benjamini–Hochberg adjusted p-values (q-values) (m,), in the input's order: the i-th smallest p times
    m / i, made non-increasing from the largest down, capped at 1."""
    p = _as_p(p_values)
    m = len(p)
    order = np.argsort(p, kind="stable")
    scaled = p[order] * m / np.arange(1, m + 1)  # (m,) in ascending order of p
    stepped = np.minimum.accumulate(scaled[::-1])[::-1]
    out = np.empty(m)
    out[order] = np.minimum(stepped, 1.0)
    return out


def adjust(p_values: Sequence[float], method: str = "holm") -> np.ndarray:
    """Adjusted p-values by `method`, one of METHODS."""
    if method == "holm":
        return holm(p_values)
    if method == "benjamini-hochberg":
        return benjamini_hochberg(p_values)
    raise ValueError(f"multiplicity method {method!r}: expected one of {', '.join(METHODS)}")


def adjusted_verdict(word: str, adjusted_p: float | None, alpha: float = ALPHA) -> str:
    """The family's verdict for a claim: its per-claim word where that word is a finding and the adjusted p-value
    is <= alpha, otherwise "undecided" (a claim already undecided, or without a p-value, stays as it is)."""
    if word not in FINDINGS or adjusted_p is None:
        return word
    return word if adjusted_p <= alpha else UNDECIDED


def resolvable(m: int, n_replicates: int, alpha: float = ALPHA) -> bool:
    """Whether a bootstrap of n_replicates can give a p-value below Holm's strictest bound alpha / m."""
    return 2 / (n_replicates + 1) <= alpha / max(1, m)
