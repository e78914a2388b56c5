"""Scoring, below both evaluation protocols (ours, `lego.engine.evaluate`, and the public eval.py's, `lego.engine.official`):
the per-object IoU and F-score@1% of a thresholded volume, block coverage, and the summary of per-object
records into the results dict (per view count: overall, sample-weighted and category-mean, and per category).
"""

from __future__ import annotations

import math
from typing import Any, Iterable, Sequence

import torch

FSCORE_THRESHOLD = 0.01  # F-score@1%
ROBUSTNESS_THRESHOLDS = (0.2, 0.3, 0.4, 0.5)  # every object's IoU is also kept at these tau (0.3: the paper's)


def coverage(out: dict, threshold: float) -> torch.Tensor | None:
    """Block coverage (b,) of one output dict (`lego.compute.metrics.block_coverage`); None without factors (naive schemes)."""
    from lego.compute.metrics import block_coverage

    factors = out.get("factors")
    if not factors:
        return None
    return block_coverage(factors["z"], factors["y"], factors["x"], threshold).cpu()


def score(volume: torch.Tensor, gt: torch.Tensor, threshold: float, *, with_fscore: bool = True
          ) -> tuple[torch.Tensor, torch.Tensor | None]:
    """volume (b, n, n, n) probabilities, gt (b, n, n, n) in {0, 1} -> IoU (b,), F-score@1% (b,) or None."""
    from lego.compute.metrics import fscore, iou

    pred = (volume >= threshold).cpu()  # Pix2Vox: torch.ge(volume, tau)
    truth = (gt > 0.5).cpu()
    return iou(pred, truth), (fscore(pred, truth, FSCORE_THRESHOLD) if with_fscore else None)


def iou_at(volume: torch.Tensor, gt: torch.Tensor, thresholds: Sequence[float]) -> dict[float, torch.Tensor]:
    """volume (b, n, n, n) probabilities, gt (b, n, n, n) -> {tau: IoU (b,) at tau} (the robustness check's)."""
    from lego.compute.metrics import iou

    truth = (gt > 0.5).cpu()
    return {float(t): iou((volume >= t).cpu(), truth) for t in thresholds}


def ceiling(gt: torch.Tensor) -> torch.Tensor:
    """gt (b, n, n, n) -> the F-score@1% of each ground truth against itself (b,): the protocol's ceiling."""
    from lego.compute.metrics import fscore_ceiling

    return fscore_ceiling((gt > 0.5).cpu(), FSCORE_THRESHOLD)


def _mean(values: Iterable[float]) -> float:
    values = list(values)
    return float(sum(values) / len(values)) if values else float("nan")


def _coverage_mean(records: list[dict[str, Any]], key: str) -> float | None:
    """Mean block coverage over the records that predicted something (None without factors)."""
    if not records or not all(r.get("block_coverage") for r in records):
        return None
    values = [r["block_coverage"][key] for r in records if not math.isnan(r["block_coverage"][key])]
    return _mean(values)


def summarize(records: list[dict[str, Any]], views: Sequence[int]) -> dict[str, Any]:
    """Per-object records {"taxonomy_id", "category", "iou": {k: v}, "fscore": {k: v} or None} ->
    {"overall": {k: ...}, "per_category": {k: {category: ...}}} (keys k as strings, for JSON)."""
    overall: dict[str, Any] = {}
    per_category: dict[str, Any] = {}
    categories: dict[str, str] = {}
    for r in records:
        categories.setdefault(r["category"], r["taxonomy_id"])
    for k in views:
        key = str(k)
        cats = {}
        for name, tid in categories.items():
            mine = [r for r in records if r["category"] == name]
            entry = {"taxonomy_id": tid, "n": len(mine), "iou": _mean(r["iou"][key] for r in mine)}
            if all(r.get("fscore") for r in mine):
                entry["fscore"] = _mean(r["fscore"][key] for r in mine)
            entry["block_coverage"] = _coverage_mean(mine, key)
            cats[name] = entry
        per_category[key] = cats
        row = {"n": len(records), "iou": _mean(r["iou"][key] for r in records),
               "iou_category_mean": _mean(c["iou"] for c in cats.values())}
        if records and all(r.get("fscore") for r in records):
            row["fscore"] = _mean(r["fscore"][key] for r in records)
            row["fscore_category_mean"] = _mean(c["fscore"] for c in cats.values())
        row["block_coverage"] = _coverage_mean(records, key)
        overall[key] = row
    return {"overall": overall, "per_category": per_category}


# ------------------------------------------------------------------------------------ the loop


def results_dict(meta: dict[str, Any], records: list[dict[str, Any]], views: Sequence[int],
                 per_object: bool = False) -> dict[str, Any]:
    """The results dict of the module docstring from per-object records (any protocol's)."""
    results = {"meta": meta, "views": list(views), **summarize(records, views)}
    if per_object:
        results["per_object"] = records
    return results
