"""The tables' data model: a setting's runs (`Group`), a cell of ours beside the paper's (`Cell`), a row or column
of cells (`Series`) and a whole table (`Table`), plus the series every table shares (the baselines, a difference).
`lego.experiments.collect` fills them from the run folders; `table_formats` and `figures` draw them."""

from __future__ import annotations

import math
import statistics
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from lego.experiments.paper import BASELINE_LABELS, BASELINE_RULE, METRICS, paper_values
from lego.experiments.table_formats import fmt


# ------------------------------------------------------------------------------------ our runs
@dataclass
class Group:
    """The finished runs (one per seed) of one setting, or why there are none."""
    value: Any
    runs: list[dict] = field(default_factory=list)
    failed: list[dict] = field(default_factory=list)  # status.json of failed runs

    @property
    def status(self) -> str:
        return "ok" if self.runs else ("failed" if self.failed else "missing")

    def stat(self, metric: str, views: int, category: str | None = None) -> tuple[float | None, float | None, int]:
        """(mean, std or None, n) of one metric over the seeds; category None = overall."""
        vals = []
        for m in self.runs:
            if category is None:
                v = (m.get("overall", {}).get(str(views)) or {}).get(metric)
            else:
                v = ((m.get("per_category", {}).get(str(views)) or {}).get(category) or {}).get(metric)
            if v is not None and not (isinstance(v, float) and math.isnan(v)):
                vals.append(float(v))
        return mean_std(vals)

    def extra(self, *keys: str) -> tuple[float | None, float | None, int]:
        """(mean, std, n) of a number under metrics["extra"][keys...] over the seeds."""
        vals = []
        for m in self.runs:
            v: Any = m.get("extra", {})
            for k in keys:
                v = v.get(k) if isinstance(v, dict) else None
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                vals.append(float(v))
        return mean_std(vals)


def mean_std(vals: list[float]) -> tuple[float | None, float | None, int]:
    if not vals:
        return None, None, 0
    return statistics.fmean(vals), (statistics.stdev(vals) if len(vals) > 1 else None), len(vals)



# ------------------------------------------------------------------------------------ cells
@dataclass
class Cell:
    mean: float | None
    std: float | None
    n: int
    status: str  # ok | missing | failed | baseline | derived | n/a (a metric the model does not have)
    paper: float | None

    def text(self, tex: bool = False, digits: int = 3) -> str:
        pm = "$\\pm$" if tex else " ± "
        if self.mean is None:
            ours = "—" if self.status in ("baseline", "derived", "n/a") else self.status
        else:
            ours = fmt(self.mean, digits) + (f"{pm}{fmt(self.std, digits)}" if self.std is not None else "")
        if self.paper is None:
            return ours
        return f"{ours} ({fmt(self.paper, digits)})"


@dataclass
class Series:
    label: str
    kind: str  # ours | baseline | derived
    cells: dict[str, dict[int, Cell]]  # metric -> views -> cell
    setting: str = ""



def baseline_series(groups: dict[Any, Group], views: list[int], category: str | None = None) -> list[Series]:
    """The trivial baselines (view-independent) from any finished run of the table (same test split)."""
    source = next((m for g in groups.values() for m in g.runs if m.get("baselines")), None)
    out = []
    for name, label in BASELINE_LABELS.items():
        b = ((source or {}).get("baselines", {}).get(name) or {}).get(BASELINE_RULE) or {}
        if category is not None:
            b = (b.get("per_category") or {}).get(category) or {}
        cells = {metric: {k: Cell(b.get(metric), None, 1 if b.get(metric) is not None else 0, "baseline", None)
                          for k in views} for metric, _ in METRICS}
        thr = (((source or {}).get("baselines", {}).get(name) or {}).get(BASELINE_RULE) or {}).get("threshold")
        out.append(Series(f"{label}" + (f" (τ={thr:g})" if thr is not None else ""), "baseline", cells, name))
    return out


def difference_series(a: Series, b: Series, paper: list[dict], table: str) -> Series:
    """b - a per view (ours from the means), beside the paper's own Difference column."""
    cells = {}
    for metric, _ in METRICS:
        pv = paper_values(paper, table, "LegoFormer-M", "difference", metric)
        row = {}
        for k, ca in a.cells[metric].items():
            cb = b.cells[metric][k]
            d = cb.mean - ca.mean if ca.mean is not None and cb.mean is not None else None
            row[k] = Cell(d, None, 0, "derived", pv.get(k))
        cells[metric] = row
    return Series("difference", "derived", cells, "difference")



# ------------------------------------------------------------------------------------ one table
@dataclass
class Table:
    ablation: str
    title: str
    preset: str | None
    views: list[int]
    series: list[Series]
    groups: dict[Any, Group]
    extras: list[tuple[str, list[str], list[list[str]]]] = field(default_factory=list)  # (caption, header, rows)
    csv_extra: list[dict] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    results_dir: Path | None = None  # where the runs' folders are (their per-object metrics: the intervals)
    images: list[tuple[str, str]] = field(default_factory=list)  # (alt text, file under figures/) of extra figures

