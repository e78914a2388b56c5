"""The discussion at the end of every ablation notebook and table, written from the numbers alone.

For each setting of an ablation and each view count of `Ablation.compare_views`, the difference to the
reference setting (the paper's choice, `Ablation.reference`) is measured on the same test objects and seeds,
with a 95% stratified-bootstrap interval (`lego.experiments.intervals`), and set beside the paper's own
difference:
  reproduced     the interval excludes zero, with the paper's sign
  contradicted   it excludes zero with the other sign (or the paper shows no difference)
  undecided      it includes zero: not a finding either way
Each setting is also set against the per-category mean grid (the category prior). Nothing here is fixed
prose: change a number in a run folder and the text changes with it.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

from lego.experiments import intervals
from lego.experiments.ablations import ABLATIONS
from lego.experiments.intervals import PAPER_TIE, WORDS, Interval  # noqa: F401  (PAPER_TIE: re-exported for tests)

LABELS = {"iou": "IoU", "fscore": "F-score", "block_coverage": "block coverage"}


@dataclass(frozen=True)
class Comparison:
    setting: str
    reference: str
    metric: str
    views: int
    interval: Interval | None  # None: a run of either setting kept no per-object metrics
    paper: float | None

    @property
    def verdict(self) -> str:
        return "no interval" if self.interval is None else intervals.verdict(self.interval, self.paper)

    def sentence(self) -> str:
        paper = "" if self.paper is None else f"; paper {self.paper:+.3f}"
        if self.interval is None:
            ours = "no per-object metrics to compare"
        else:
            i = self.interval
            ours = (f"ours {i.text()} (95% interval, {i.n_seeds} seed{'s' * (i.n_seeds > 1)} × {i.n_objects} "
                    f"paired objects)")
        return (f"{self.setting} − {self.reference}, {LABELS.get(self.metric, self.metric)} at {self.views} "
                f"view{'s' * (self.views > 1)}: {ours}{paper} → **{self.verdict}**")


@lru_cache(maxsize=256)
def _per_object(run_dir: str, mtime_ns: int):
    from lego.experiments.measure import read_per_object

    return read_per_object(run_dir)


def per_object_by_seed(table, group) -> dict[int, "pd.DataFrame"] | None:  # noqa: F821
    """{seed: per-object frame} of a group's runs, or None when the table has no folder or a run kept none."""
    if table.results_dir is None:
        return None
    frames = {}
    for run in group.runs:
        folder = Path(run.get("_folder") or Path(table.results_dir) / table.ablation / run["run_id"])
        path = folder / "per_object.csv.gz"
        frame = _per_object(str(folder), path.stat().st_mtime_ns) if path.is_file() else None
        if frame is None:
            return None
        frames[int(run.get("seed", 0))] = frame
    return frames


def _cell(series, metric: str, views: int):
    cell = series.cells.get(metric, {}).get(views)
    return cell if cell is not None and cell.mean is not None else None


def comparisons(table) -> list[Comparison]:
    """Every setting against the reference setting, at each comparison view count, for IoU and F-score."""
    abl = ABLATIONS[table.ablation]
    ours = {s.setting: s for s in table.series if s.kind == "ours"}
    ref = ours.get(abl.setting(abl.reference))
    groups = {abl.setting(v): g for v, g in table.groups.items()}
    out = []
    if ref is None:
        return out
    ref_frames = per_object_by_seed(table, groups[ref.setting])
    for value in abl.values:
        s = ours.get(abl.setting(value))
        if s is None or s is ref:
            continue
        frames = per_object_by_seed(table, groups[s.setting])
        for metric in ("iou", "fscore"):
            for k in abl.compare_views:
                a, b = _cell(s, metric, k), _cell(ref, metric, k)
                if a is None or b is None:
                    continue
                interval = None
                if frames is not None and ref_frames is not None:
                    d, strata = intervals.paired_differences(frames, ref_frames, metric, k)
                    interval = intervals.stratified_bootstrap(d, strata)
                paper = a.paper - b.paper if a.paper is not None and b.paper is not None else None
                out.append(Comparison(s.label, ref.label, metric, k, interval, paper))
    return out


def prior_frame(table, group) -> "pd.DataFrame | None":  # noqa: F821
    """The category prior's per-object IoU on the group's dataset, shaped like a run's per-object frame (it
    predicts the same grid whatever the view count: one row per object and view count of the runs)."""
    from lego.experiments.plan import baselines_per_object_path
    from lego.jobs.baselines import read_per_object

    if table.results_dir is None or not group.runs:
        return None
    data_dir = group.runs[0].get("params", {}).get("DATA_DIR")
    frame = read_per_object(baselines_per_object_path(table.results_dir, data_dir)) if data_dir else None
    if frame is None:
        return None
    import pandas as pd

    prior = frame[(frame["baseline"] == "category_mean") & (frame["rule"] == "best_train")]
    views = sorted({int(k) for r in group.runs for k in r.get("views", [])})
    return pd.concat([prior.assign(views=k) for k in views], ignore_index=True)


def prior_lines(table) -> list[str]:
    """Each setting's IoU against the per-category mean grid at the comparison view counts, paired by test
    object, with a 95% interval (`lego.experiments.intervals`; the prior is the same in every seed)."""
    abl = ABLATIONS[table.ablation]
    prior = next((s for s in table.series if s.kind == "baseline" and s.setting == "category_mean"), None)
    groups = {abl.setting(v): g for v, g in table.groups.items()}
    lines = []
    for s in (x for x in table.series if x.kind == "ours"):
        group = groups.get(s.setting)
        frames = per_object_by_seed(table, group) if group is not None else None
        prior_objects = prior_frame(table, group) if frames else None
        parts = []
        for k in abl.compare_views:
            c = _cell(s, "iou", k)
            p = _cell(prior, "iou", k) if prior is not None else None
            if c is None or p is None:
                continue
            interval = None
            if frames and prior_objects is not None:
                d, strata = intervals.paired_differences(frames, {seed: prior_objects for seed in frames}, "iou", k)
                interval = intervals.stratified_bootstrap(d, strata)
            if interval is None:
                parts.append(f"{c.mean:.3f} vs {p.mean:.3f} at {k} view{'s' * (k > 1)} (no per-object metrics)")
                continue
            word = "above" if interval.low > 0 else ("below" if interval.high < 0 else "level with")
            parts.append(f"{word} it at {k} view{'s' * (k > 1)} ({c.mean:.3f} vs {p.mean:.3f}; {interval.text()})")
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
                 f"{ABLATIONS[table.ablation].label(abl.reference)}, on the same test objects and seeds, with its 95% "
                 "stratified-bootstrap interval (objects resampled within their category, and seeds): "
                 "**reproduced** when the interval excludes zero with the paper's sign, **contradicted** when it "
                 "excludes zero with the other sign (or the paper shows no difference), **undecided** when it "
                 "includes zero.")
    if seeds == [1]:
        lines[-1] += " With one seed the intervals cover the test objects only, not seed-to-seed variation."
    lines.append("")
    if comps:
        verdicts = [c.verdict for c in comps]
        order = [*WORDS, *sorted(set(verdicts) - set(WORDS))]
        lines.append(f"Of {len(comps)} comparisons: "
                     + ", ".join(f"{verdicts.count(v)} {v}" for v in order if verdicts.count(v)) + ".")
        lines.append("")
        lines += [f"- {c.sentence()}" for c in comps]
    else:
        lines.append("Not enough finished settings to compare yet (the reference setting and one other are needed).")
    prior = prior_lines(table)
    if prior:
        lines += ["", "Against the per-category mean grid (the category prior, IoU; the paired difference and its 95% "
                      "interval: above or below when the interval excludes zero):", *prior]
    missing = missing_settings(table)
    if missing:
        lines += ["", f"Not run yet: {', '.join(missing)}."]
    return "\n".join(lines) + "\n"
