"""Robust to the threshold and to the F-score's ceiling.

IoU needs an occupancy threshold tau (the paper's 0.3). A verdict that holds at tau = 0.3 and flips at 0.4 is
a property of the threshold, not of the models; so the evaluation also writes every object's IoU at each tau of
`THRESHOLDS` (columns `iou_column(tau)` of per_object.csv.gz), and

    threshold_word   "robust" when a comparison's verdict is the same at every tau measured, "fragile" when it
                     changes (the verdicts at each tau are listed beside it)
    chosen_threshold the tau of THRESHOLDS with the highest mean IoU on the val split: a threshold chosen per
                     model without looking at the test split (evaluation only)

The F-score@1% protocol (8,192 points per surface) cannot reach 1 even for a perfect prediction: F(ground
truth, ground truth) depends on the object's size (`lego.compute.metrics.fscore_ceiling`). `relative_fscore`
is F over that ceiling, printed beside the raw F.
"""

from __future__ import annotations

import math
from typing import Mapping

from lego.compute.scoring import ROBUSTNESS_THRESHOLDS as THRESHOLDS  # noqa: F401 (the tau every verdict is checked at; re-exported)

ROBUST, FRAGILE = "robust", "fragile"
CEILING_COLUMN = "fscore_ceiling"  # per_object.csv.gz: F-score@1% of the ground truth against itself


def iou_column(tau: float) -> str:
    """The per-object column of IoU at tau: "iou_tau0.4"."""
    return f"iou_tau{tau:g}"


def threshold_word(verdicts: Mapping[float, str]) -> str | None:
    """{tau: verdict} -> "robust" when every tau gives the same verdict, "fragile" when they differ; None when
    fewer than two thresholds were measured (nothing to compare)."""
    words = [w for w in verdicts.values() if w is not None]
    if len(words) < 2:
        return None
    return ROBUST if len(set(words)) == 1 else FRAGILE


def chosen_threshold(mean_iou: Mapping[float, float]) -> float:
    """{tau: mean IoU on the val split} -> the tau with the highest mean IoU; a tie goes to the tau nearest the
    paper's 0.3 (then the lower). NaN means are ignored; ValueError when none is a number."""
    finite = {float(t): float(v) for t, v in mean_iou.items() if v is not None and math.isfinite(v)}
    if not finite:
        raise ValueError("chosen_threshold: no finite mean IoU to choose a threshold from")
    best = max(finite.values())
    tied = [t for t, v in finite.items() if v == best]
    return min(tied, key=lambda t: (abs(t - 0.3), t))


def relative_fscore(fscore: float, ceiling: float) -> float:
    """F-score over its ceiling (F of the ground truth against itself); NaN when the ceiling is 0 or missing."""
    if ceiling is None or not math.isfinite(ceiling) or ceiling <= 0 or fscore is None:
        return float("nan")
    return float(fscore) / float(ceiling)
