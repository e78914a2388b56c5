"""The paper's tables, transcribed (lego/experiments/paper_tables/*.csv: tidy rows of table, model, setting,
views, category, metric, value), and the metrics and baselines every table of ours shows beside them."""

from __future__ import annotations

import csv
import os
from pathlib import Path
from typing import Any

from lego.data.taxonomy import CATEGORIES

METRICS = (("iou", "IoU"), ("fscore", "F-score@1%"), ("block_coverage", "block coverage"))  # block coverage: ours only
BASELINE_RULE = "best_train"  # the baselines' threshold: the one that scores best on the training split
BASELINE_LABELS = {"mean_grid": "mean training grid", "category_mean": "per-category mean grid"}
CATEGORY_ORDER = tuple(CATEGORIES.values())
PAPER_DIR = Path(__file__).resolve().parent / "paper_tables"  # the paper's tables, transcribed (package data)


def load_paper(paper_dir: str | os.PathLike) -> list[dict[str, Any]]:
    """Every transcribed value: dicts with table, model, setting, views (int or None), category, metric, value."""

    rows = []
    for path in sorted(Path(paper_dir).glob("*.csv")):
        with open(path, newline="") as f:
            for r in csv.DictReader(f):
                rows.append({**r, "views": int(r["views"]) if r["views"] else None, "value": float(r["value"])})
    return rows


def paper_values(paper: list[dict], table: str, model: str, setting: str, metric: str,
                 category: str = "overall") -> dict[int, float]:
    """{views: value} of one series of one paper table."""
    return {r["views"]: r["value"] for r in paper if r["table"] == table and r["model"] == model
            and r["setting"] == setting and r["metric"] == metric and r["category"] == category}
