"""The discussion at the end of every ablation notebook and table, written from the numbers alone.

For each setting of an ablation and each view count of `Ablation.compare_views`, the difference to the
reference setting (the paper's choice, `Ablation.reference`) is set beside the paper's own difference:
  reproduces        same sign as the paper's and larger than the seed spread
  does not reproduce opposite sign and larger than the seed spread
  within the spread  no larger than the seed spread: not a finding
  one seed          no spread measured yet: the sign alone is not a finding
where the seed spread of a difference is sqrt(s_a^2 + s_b^2) of the two settings' standard deviations
over seeds. Each setting is also set against the per-category mean grid (the category prior). Nothing
here is fixed prose: change a number in a run folder and the text changes with it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from lego.experiments.ablations import ABLATIONS

PAPER_TIE = 0.005  # a paper difference below this is "no difference" (the paper prints 3 decimals)
LABELS = {"iou": "IoU", "fscore": "F-score", "block_coverage": "block coverage"}


@dataclass(frozen=True)
class Comparison:
    setting: str
    reference: str
    metric: str
    views: int
    ours: float
    spread: float | None  # None: fewer than two seeds on either side
    paper: float | None

    @property
    def verdict(self) -> str:
        if self.spread is None:
            return "one seed"
        if abs(self.ours) <= self.spread:
            return "within the spread"
        if self.paper is None or abs(self.paper) < PAPER_TIE:
            return "the paper shows no difference"
        return "reproduces" if (self.ours > 0) == (self.paper > 0) else "does not reproduce"

    def sentence(self) -> str:
        spread = "one seed" if self.spread is None else f"± {self.spread:.3f} over seeds"
        paper = "" if self.paper is None else f"; paper {self.paper:+.3f}"
        return (f"{self.setting} − {self.reference}, {LABELS.get(self.metric, self.metric)} at {self.views} "
                f"view{'s' * (self.views > 1)}: ours {self.ours:+.3f} ({spread}){paper} → **{self.verdict}**")


def _cell(series, metric: str, views: int):
    cell = series.cells.get(metric, {}).get(views)
    return cell if cell is not None and cell.mean is not None else None


def comparisons(table) -> list[Comparison]:
    """Every setting against the reference setting, at each comparison view count, for IoU and F-score."""
    abl = ABLATIONS[table.ablation]
    ours = {s.setting: s for s in table.series if s.kind == "ours"}
    ref = ours.get(abl.setting(abl.reference))
    out = []
    if ref is None:
        return out
    for value in abl.values:
        s = ours.get(abl.setting(value))
        if s is None or s is ref:
            continue
        for metric in ("iou", "fscore"):
            for k in abl.compare_views:
                a, b = _cell(s, metric, k), _cell(ref, metric, k)
                if a is None or b is None:
                    continue
                spread = (math.hypot(a.std, b.std) if a.std is not None and b.std is not None else None)
                paper = a.paper - b.paper if a.paper is not None and b.paper is not None else None
                out.append(Comparison(s.label, ref.label, metric, k, a.mean - b.mean, spread, paper))
    return out


def prior_lines(table) -> list[str]:
    """Each setting's IoU against the per-category mean grid, at the comparison view counts."""
    abl = ABLATIONS[table.ablation]
    prior = next((s for s in table.series if s.kind == "baseline" and s.setting == "category_mean"), None)
    lines = []
    for s in (x for x in table.series if x.kind == "ours"):
        parts = []
        for k in abl.compare_views:
            c = _cell(s, "iou", k)
            p = _cell(prior, "iou", k) if prior is not None else None
            if c is None or p is None:
                continue
            gap = c.mean - p.mean
            word = "above" if gap > (c.std or 0) else ("below" if gap < -(c.std or 0) else "level with")
            parts.append(f"{word} it at {k} view{'s' * (k > 1)} ({c.mean:.3f} vs {p.mean:.3f})")
        if parts:
            lines.append(f"- {s.label}: " + "; ".join(parts))
    return lines


def missing_settings(table) -> list[str]:
    return [s.label for s in table.series if s.kind == "ours"
            and not any(c.mean is not None for row in s.cells.values() for c in row.values())]


def markdown(table) -> str:
    """The discussion of one table (`lego.experiments.collect.build_table`) as markdown."""
    abl = ABLATIONS[table.ablation]
    comps = comparisons(table)
    lines = [f"### What this sweep shows: {abl.title.lower()}", ""]
    seeds = sorted({len(g.runs) for g in table.groups.values() if g.runs})
    lines.append(f"Seeds per setting: {', '.join(map(str, seeds)) or 'none finished yet'}. "
                 "Each difference is against the paper's choice, "
                 f"{ABLATIONS[table.ablation].label(abl.reference)}; a difference no larger than its seed spread "
                 "is not a finding.")
    lines.append("")
    if comps:
        counts = {v: sum(c.verdict == v for c in comps) for v in
                  ("reproduces", "does not reproduce", "within the spread", "one seed", "the paper shows no difference")}
        lines.append("Of " + f"{len(comps)} comparisons: " + ", ".join(f"{n} {v}" for v, n in counts.items() if n) + ".")
        lines.append("")
        lines += [f"- {c.sentence()}" for c in comps]
    else:
        lines.append("Not enough finished settings to compare yet (the reference setting and one other are needed).")
    prior = prior_lines(table)
    if prior:
        lines += ["", "Against the per-category mean grid (the category prior, IoU):", *prior]
    missing = missing_settings(table)
    if missing:
        lines += ["", f"Not run yet: {', '.join(missing)}."]
    return "\n".join(lines) + "\n"
