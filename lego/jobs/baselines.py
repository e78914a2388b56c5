"""Trivial baselines a trained model must clearly beat, scored with the same metrics.

  mean_grid       the mean of all training voxel grids, thresholded, predicted for every test object;
  category_mean   the mean training grid of the object's own category (the global mean grid for a
                  category without training objects).

Each is reported at two thresholds:
  "best_train"  the threshold (on a 0.05 grid from 0.05 to 0.95) that gives the highest mean IoU on
                the TRAINING set itself (the grid predicted for each training object against it); a
                baseline may fairly tune this, since it is fit on training data only;
  "tau"         cfg.threshold (0.3, the paper's tau), as for the model.
IoU and F-score@1% come from `lego.compute.metrics` via `lego.compute.scoring.score`, summarised per category and
overall (sample and category means) exactly like `lego.engine.evaluate`.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np
import torch

from lego.base.errors import DataError

THRESHOLDS = tuple(round(t, 2) for t in np.arange(0.05, 0.951, 0.05))


def load_grids(data_root: str | os.PathLike, split: str, max_objects: int | None = None):
    """-> (grids bool (n, 32, 32, 32) tensor, list of ObjectRecord) of `split`."""
    from lego.data.binvox import read_binvox
    from lego.data.shapenet import list_objects

    objects = list_objects(data_root, split)
    if max_objects is not None:
        objects = objects[:max_objects]
    if not objects:
        raise DataError(f"{data_root}: split {split!r} has no objects (expected a non-empty {split} list)")
    grids = torch.from_numpy(np.stack([read_binvox(o.voxel, expected_dim=32) for o in objects]))
    return grids, objects


def _mean_iou(pred: torch.Tensor, gts: torch.Tensor) -> float:
    """pred (n, N, N, N) or (N, N, N) bool against gts (n, N, N, N) bool -> mean IoU."""
    from lego.compute.metrics import iou

    pred = pred.expand_as(gts) if pred.ndim == 3 else pred
    return float(iou(pred.contiguous(), gts).mean())


def best_threshold(probs: torch.Tensor, gts: torch.Tensor) -> tuple[float, float]:
    """probs (n, N, N, N) predicted per object, gts (n, N, N, N) -> (threshold, mean IoU) best on these."""
    scores = [(_mean_iou(probs >= t, gts), t) for t in THRESHOLDS]
    best_iou, t = max(scores)
    return float(t), best_iou


def fit_baselines(data_root: str | os.PathLike) -> dict[str, Any]:
    """The baselines' grids and best training thresholds, from the training split."""
    grids, objects = load_grids(data_root, "train")
    mean = grids.float().mean(0)  # (N, N, N)
    cats = sorted({o.category for o in objects})
    cat_mean = {c: grids[[i for i, o in enumerate(objects) if o.category == c]].float().mean(0) for c in cats}
    per_object_cat = torch.stack([cat_mean[o.category] for o in objects])  # (n, N, N, N)
    t_mean, iou_mean = best_threshold(mean.expand_as(grids), grids)
    t_cat, iou_cat = best_threshold(per_object_cat, grids)
    return {"mean": mean, "category_mean": cat_mean, "n_train": len(objects),
            "best_threshold": {"mean_grid": t_mean, "category_mean": t_cat},
            "train_iou_at_best": {"mean_grid": iou_mean, "category_mean": iou_cat}}


def evaluate_baselines(data_root: str | os.PathLike, *, split: str = "test", tau: float = 0.3,
                       max_objects: int | None = None, with_fscore: bool = True) -> dict[str, Any]:
    """Score both baselines on `split` at the best training threshold and at `tau`. Returns
    {"meta": {...}, "baselines": {name: {rule: {"threshold", "overall": {"all": ...}, "per_category": {"all": ...},
    "per_object": [records]}}}} (a record: taxonomy_id, model_id, category, iou and fscore {"all": value})."""
    from lego.compute.scoring import score, summarize

    fitted = fit_baselines(data_root)
    gts, objects = load_grids(data_root, split, max_objects)
    preds = {
        "mean_grid": fitted["mean"].expand_as(gts),
        "category_mean": torch.stack([fitted["category_mean"].get(o.category, fitted["mean"]) for o in objects]),
    }
    out: dict[str, Any] = {}
    for name, probs in preds.items():
        out[name] = {}
        for rule, t in (("best_train", fitted["best_threshold"][name]), ("tau", tau)):
            ious, fs = score(probs, gts.float(), t, with_fscore=with_fscore)
            records = [{"taxonomy_id": o.taxonomy_id, "model_id": o.model_id, "category": o.category,
                        "iou": {"all": float(ious[i])}, "fscore": {"all": float(fs[i])} if fs is not None else None}
                       for i, o in enumerate(objects)]
            out[name][rule] = {"threshold": t, **summarize(records, ["all"]), "per_object": records}
    meta = {"data_root": str(data_root), "split": split, "n_objects": len(objects), "n_train": fitted["n_train"],
            "tau": tau, "thresholds_searched": list(THRESHOLDS),
            "train_iou_at_best": fitted["train_iou_at_best"],
            "threshold_rules": {"best_train": "highest mean IoU on the training split (0.05 grid)",
                                "tau": "cfg.threshold, as for the model"}}
    return {"meta": meta, "baselines": out}


PER_OBJECT_FIELDS = ("baseline", "rule", "threshold", "taxonomy_id", "model_id", "category", "iou", "fscore")


def per_object_csv(results: dict[str, Any]) -> bytes:
    """`evaluate_baselines`' per-object records -> gzipped CSV bytes (no timestamp: the same bytes for the same
    results), one row per (baseline, rule, object): what the discussion pairs a model's objects with."""
    import csv
    import gzip
    import io

    text = io.StringIO()
    writer = csv.writer(text, lineterminator="\n")
    writer.writerow(PER_OBJECT_FIELDS)
    for name, rules in results["baselines"].items():
        for rule, r in rules.items():
            for o in r.get("per_object", []):
                fs = o.get("fscore")
                writer.writerow([name, rule, r["threshold"], o["taxonomy_id"], o["model_id"], o["category"],
                                 f"{o['iou']['all']:.6f}", "" if fs is None else f"{fs['all']:.6f}"])
    return gzip.compress(text.getvalue().encode(), mtime=0)


def read_per_object(path: str | os.PathLike):
    """The per-object baselines CSV (`per_object_csv`) as a DataFrame, or None when there is none."""
    import pandas as pd

    if not os.path.isfile(path):
        return None
    return pd.read_csv(path, dtype={"taxonomy_id": str, "model_id": str, "category": str})


def baselines_markdown(results: dict[str, Any]) -> str:
    """One table: each baseline at each threshold rule, overall IoU/F-score (sample and category means)."""
    m = results["meta"]
    lines = [f"Trivial baselines on split `{m['split']}` ({m['n_objects']} objects; fit on {m['n_train']} training "
             "objects)", "",
             "| baseline | threshold | IoU (samples) | IoU (categories) | F-score@1% (samples) | F-score@1% (categories) |",
             "|---|---|---:|---:|---:|---:|"]
    for name, rules in results["baselines"].items():
        for rule, r in rules.items():
            o = r["overall"]["all"]
            label = f"{r['threshold']:.2f} ({'best on train' if rule == 'best_train' else 'tau'})"
            f = (lambda x: "" if x is None else f"{x:.4f}")
            lines.append(f"| {name} | {label} | {f(o['iou'])} | {f(o['iou_category_mean'])} | "
                         f"{f(o.get('fscore'))} | {f(o.get('fscore_category_mean'))} |")
    return "\n".join(lines) + "\n"
