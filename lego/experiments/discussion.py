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

Beside each verdict (where the run folders hold what it needs):
  half-width     half the interval's width, the smallest difference this design tells from zero (about half
                 the time; `Interval.detectable` at 80%), beside the paper's difference
  adjusted       the family's verdict: Holm–Bonferroni over every comparison of the family (`Family`: all the
                 tables of one `collect`, or the table alone), from each interval's bootstrap p-value
                 (`lego.experiments.multiplicity`); a finding the family does not keep becomes undecided
  P(A > B)       the share of paired (seed, object) cells where the setting beats the reference
  tau            IoU verdicts at every tau of `lego.experiments.robustness.THRESHOLDS` and at each model's own
                 tau chosen on the val split: robust, or fragile when the verdict changes
  ceiling        for F-score, the difference of F over each object's ceiling (F of its ground truth against
                 itself), beside the raw difference
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import lru_cache
from pathlib import Path

import numpy as np

from lego.experiments import distributions, intervals, multiplicity, robustness
from lego.experiments.ablations import ABLATIONS
from lego.experiments.intervals import PAPER_TIE, WORDS, Interval  # noqa: F401  (PAPER_TIE: re-exported for tests)

LABELS = {"iou": "IoU", "fscore": "F-score", "block_coverage": "block coverage"}


EVALUATED_ON = {  # what the per-object files of an evaluation score (None: the run folder's own)
    None: "the development split (the test split of the dataset the models were trained on, read while the recipe "
          "was chosen)",
    "confirmation": "the confirmation test set (the same generator drawn with another dataset seed: objects no "
                    "choice has seen)",
}
CHOSEN = "val"  # the key of the verdict at each model's own tau, chosen on the val split (robustness)
RELATIVE = "fscore_relative"  # per-object F over its ceiling, added to the frames (robustness.relative_fscore)


@dataclass(frozen=True)
class Comparison:
    setting: str
    reference: str
    metric: str
    views: int
    interval: Interval | None  # None: a run of either setting kept no per-object metrics
    paper: float | None
    superiority: Interval | None = None  # P(setting > reference) over the paired cells
    by_threshold: dict = field(default_factory=dict)  # IoU: {"0.2": verdict, ..., CHOSEN: verdict}
    relative: Interval | None = None  # F-score: the paired difference of F over its ceiling
    adjusted_p: float | None = None  # the family's adjusted p-value (`Family`)
    method: str | None = None  # the adjustment that gave adjusted_p

    @property
    def verdict(self) -> str:
        return "no interval" if self.interval is None else intervals.verdict(self.interval, self.paper)

    @property
    def adjusted_verdict(self) -> str | None:
        return None if self.adjusted_p is None else multiplicity.adjusted_verdict(self.verdict, self.adjusted_p)

    @property
    def threshold_word(self) -> str | None:
        return robustness.threshold_word(self.by_threshold)

    def sentence(self) -> str:
        paper = "" if self.paper is None else f"; paper {self.paper:+.3f}"
        if self.interval is None:
            ours = "no per-object metrics to compare"
        else:
            i = self.interval
            ours = (f"ours {i.text()} (95% interval, {i.n_seeds} seed{'s' * (i.n_seeds > 1)} × {i.n_objects} "
                    f"paired objects)")
            paper += f", half-width ±{i.half_width:.3f} (80% detected: ±{i.detectable():.3f})"
        text = (f"{self.setting} − {self.reference}, {LABELS.get(self.metric, self.metric)} at {self.views} "
                f"view{'s' * (self.views > 1)}: {ours}{paper} → **{self.verdict}**")
        return text + "".join(f"; {part}" for part in self.details())

    def details(self) -> list[str]:
        """What stands beside the verdict: the family's verdict, P(A > B), the tau word, F over its ceiling."""
        parts = []
        if self.adjusted_verdict is not None:
            parts.append(f"{multiplicity.METHOD_LABELS[self.method]}: **{self.adjusted_verdict}** (p = {self.interval.p_value:.4f}, "
                         f"adjusted {self.adjusted_p:.4f})")
        if self.superiority is not None:
            parts.append(f"P({self.setting} > {self.reference}) = {self.superiority.mean:.2f} "
                         f"[{self.superiority.low:.2f}, {self.superiority.high:.2f}]")
        word = self.threshold_word
        if word is not None:
            at = ", ".join(f"{'τ chosen on val' if t == CHOSEN else f'τ={t}'}: {v}" for t, v in self.by_threshold.items())
            parts.append(f"τ: **{word}** ({at})")
        if self.relative is not None:
            parts.append(f"F over its ceiling: {self.relative.text()}")
        return parts


@dataclass(frozen=True)
class Family:
    """The comparisons of several tables, their p-values adjusted together (`family_of`)."""
    comparisons: dict  # {ablation: [Comparison with adjusted_p]}
    size: int  # the comparisons adjusted together (those with a p-value)
    method: str = "holm"


def adjusted(comps: list[Comparison], method: str = "holm") -> list[Comparison]:
    """The comparisons with their p-values adjusted together by `method` (those without an interval left as
    they are)."""
    judged = [i for i, c in enumerate(comps) if c.interval is not None and c.interval.p_value is not None]
    q = multiplicity.adjust([comps[i].interval.p_value for i in judged], method)
    out = list(comps)
    for i, qi in zip(judged, q):
        out[i] = replace(comps[i], adjusted_p=float(qi), method=method)
    return out


def family_of(tables, method: str = "holm", evaluation: str | None = None) -> Family:
    """Every comparison of `tables` (one per ablation), adjusted as one family: the paper's claims tested here."""
    comps = [(t.ablation, comparisons(t, evaluation)) for t in tables]
    flat = adjusted([c for _, cs in comps for c in cs], method)
    out, start = {}, 0
    for name, cs in comps:
        out[name] = flat[start:start + len(cs)]
        start += len(cs)
    return Family(out, sum(c.adjusted_p is not None for c in flat), method)


@lru_cache(maxsize=256)
def _per_object(run_dir: str, mtime_ns: int):
    from lego.experiments.measure import read_per_object

    return read_per_object(run_dir)


def per_object_by_seed(table, group, evaluation: str | None = None) -> dict[int, "pd.DataFrame"] | None:  # noqa: F821
    """{seed: per-object frame} of a group's runs, or None when the table has no folder or a run kept none; with
    `evaluation` the frames of that subfolder of each run folder (e.g. "confirmation",
    `lego.experiments.confirmation`) of the runs that were scored there (None when none was), else the run's own
    (the development split)."""
    if table.results_dir is None:
        return None
    frames = {}
    for run in group.runs:
        folder = Path(run.get("_folder") or Path(table.results_dir) / table.ablation / run["run_id"])
        folder = folder / evaluation if evaluation else folder
        path = folder / "per_object.csv.gz"
        frame = _per_object(str(folder), path.stat().st_mtime_ns) if path.is_file() else None
        if frame is None and evaluation:
            continue  # a run not (yet) scored on that test set: the seeds that were
        if frame is None:
            return None
        frames[int(run.get("seed", 0))] = frame
    return frames or None


def profiles(table, views: int, metric: str = "iou", evaluation: str | None = None) -> dict[str, "np.ndarray"]:
    """{setting label: its per-object `metric` at `views` over all its seeds, (seeds * objects,)} of every setting
    with per-object files: the input of `lego.experiments.figures.profile_figure`."""
    abl = ABLATIONS[table.ablation]
    groups = {abl.setting(v): g for v, g in table.groups.items()}
    out = {}
    for s in (x for x in table.series if x.kind == "ours"):
        group = groups.get(s.setting)
        frames = per_object_by_seed(table, group, evaluation) if group is not None and group.runs else None
        scores = np.concatenate([f.loc[f["views"] == views, metric].to_numpy(dtype=float)
                                 for f in frames.values()]) if frames else np.zeros(0)
        if scores.size:
            out[s.label] = scores
    return out


def _cell(series, metric: str, views: int):
    cell = series.cells.get(metric, {}).get(views)
    return cell if cell is not None and cell.mean is not None else None


def _with_derived_columns(frames: dict, runs: list[dict]) -> dict:
    """Per-object frames by seed, with the IoU at each run's own tau (CHOSEN, from its metrics.json val_iou_at)
    and F over its ceiling (RELATIVE) added where the frame has what they need."""
    tau_of = {}
    for run in runs:
        at = run.get("val_iou_at") or {}
        means = {float(t): float(np.mean(list(v.values()))) for t, v in at.items() if v}
        if means:
            tau_of[int(run.get("seed", 0))] = robustness.chosen_threshold(means)
    out = {}
    for seed, f in frames.items():
        f = f.copy()
        column = robustness.iou_column(tau_of[seed]) if seed in tau_of else None
        f[CHOSEN] = f[column] if column in f.columns else np.nan
        if robustness.CEILING_COLUMN in f.columns:
            f[RELATIVE] = f["fscore"] / f[robustness.CEILING_COLUMN].where(f[robustness.CEILING_COLUMN] > 0)
        else:
            f[RELATIVE] = np.nan
        out[seed] = f
    return out


def _interval(frames, ref_frames, column: str, views: int) -> tuple[Interval | None, np.ndarray, np.ndarray]:
    """(interval of the paired difference of `column`, d (seeds, objects), strata) of two settings' frames; None
    when a frame lacks the column (e.g. a run evaluated before EVAL_VERSION 2 kept no IoU at other thresholds)."""
    if not all(column in f.columns for f in (*frames.values(), *ref_frames.values())):
        return None, np.zeros((0, 0)), np.zeros(0, dtype=object)
    d, strata = intervals.paired_differences(frames, ref_frames, column, views)
    return intervals.stratified_bootstrap(d, strata), d, strata


def _measured(frames, ref_frames, metric: str, views: int, paper: float | None) -> dict:
    """The interval of `metric` and what stands beside it (Comparison's optional fields)."""
    interval, d, strata = _interval(frames, ref_frames, metric, views)
    out = {"interval": interval}
    if interval is None:
        return out
    out["superiority"] = distributions.probability_of_superiority(d, strata)
    if metric == "iou":
        by = {}
        for key, column in [*((f"{t:g}", robustness.iou_column(t)) for t in robustness.THRESHOLDS), (CHOSEN, CHOSEN)]:
            at, _, _ = _interval(frames, ref_frames, column, views)
            if at is not None:
                by[key] = intervals.verdict(at, paper)
        out["by_threshold"] = by
    if metric == "fscore":
        out["relative"] = _interval(frames, ref_frames, RELATIVE, views)[0]
    return out


def claims(table) -> tuple[object | None, list[tuple[object, object, list[tuple[str, int, float | None]]]]]:
    """What a table compares: (the reference setting's series, [(value, its series, [(metric, views, the paper's
    difference or None)])]) for every other setting with a cell of each metric at each comparison view count on
    both sides; (None, []) without the reference."""
    abl = ABLATIONS[table.ablation]
    ours = {s.setting: s for s in table.series if s.kind == "ours"}
    ref = ours.get(abl.setting(abl.reference))
    if ref is None:
        return None, []
    out = []
    for value in abl.values:
        s = ours.get(abl.setting(value))
        if s is None or s is ref:
            continue
        cells = []
        for metric in ("iou", "fscore"):
            for k in abl.compare_views:
                a, b = _cell(s, metric, k), _cell(ref, metric, k)
                if a is not None and b is not None:
                    cells.append((metric, k, a.paper - b.paper if a.paper is not None and b.paper is not None else None))
        out.append((value, s, cells))
    return ref, out


def comparisons(table, evaluation: str | None = None) -> list[Comparison]:
    """Every setting against the reference setting, at each comparison view count, for IoU and F-score."""
    ref, settings = claims(table)
    if ref is None:
        return []
    abl = ABLATIONS[table.ablation]
    ref_group = table.groups[abl.reference]
    ref_frames = per_object_by_seed(table, ref_group, evaluation)
    if ref_frames is not None:
        ref_frames = _with_derived_columns(ref_frames, ref_group.runs)
    out = []
    for value, s, cells in settings:
        frames = per_object_by_seed(table, table.groups[value], evaluation)
        if frames is not None:
            frames = _with_derived_columns(frames, table.groups[value].runs)
        for metric, k, paper in cells:
            measured = {"interval": None}
            if frames is not None and ref_frames is not None:
                measured = _measured(frames, ref_frames, metric, k, paper)
            out.append(Comparison(s.label, ref.label, metric, k, paper=paper, **measured))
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


def ceiling_line(table, evaluation: str | None = None) -> str | None:
    """The F-score ceiling of the table's test objects (F of each ground truth against itself), by category, from
    the reference setting's per-object file (the ceiling does not depend on the model); None without one."""
    abl = ABLATIONS[table.ablation]
    group = table.groups.get(abl.reference)
    frames = per_object_by_seed(table, group, evaluation) if group is not None and group.runs else None
    if not frames:
        return None
    f = next(iter(frames.values()))
    if robustness.CEILING_COLUMN not in f.columns or f[robustness.CEILING_COLUMN].isna().all():
        return None
    per_object = f.drop_duplicates(["taxonomy_id", "model_id"])
    by_category = per_object.groupby("category")[robustness.CEILING_COLUMN].mean().sort_values()
    return (f"F-score ceiling (F-score@1% of each test object's ground truth against itself: what a perfect "
            f"prediction scores under the protocol): mean {per_object[robustness.CEILING_COLUMN].mean():.3f} over "
            f"{len(per_object)} objects, from {by_category.iloc[0]:.3f} ({by_category.index[0]}) to "
            f"{by_category.iloc[-1]:.3f} ({by_category.index[-1]}) by category; per-category F-scores partly rank "
            "this ceiling, so each F-score comparison also gives the difference of F over it.")


def markdown(table, family: Family | None = None, evaluation: str | None = None) -> str:
    """The discussion of one table (`lego.experiments.collect.build_table`) as markdown; its comparisons adjusted
    within `family` (`family_of` over all the tables collected together, of the same `evaluation`), or within this
    table alone. `evaluation`: whose per-object files (`per_object_by_seed`); the category prior is compared on
    the run folders' own evaluation only (its baselines are of that dataset)."""
    abl = ABLATIONS[table.ablation]
    if family is not None and table.ablation in family.comparisons:
        comps, m = family.comparisons[table.ablation], family.size
        scope = f"over the family of all {m} comparisons of the tables collected together"
    else:
        comps = adjusted(comparisons(table, evaluation))
        m = sum(c.adjusted_p is not None for c in comps)
        scope = f"over this table's {m} comparisons"
    lines = [f"### What this sweep shows: {abl.title.lower()}", ""]
    seeds = sorted({len(g.runs) if evaluation is None else len(per_object_by_seed(table, g, evaluation) or ())
                    for g in table.groups.values() if g.runs})
    against = "the paper's choice" if abl.paper_table else "the reference"
    words = ("**reproduced** when the interval excludes zero with the paper's sign, **contradicted** when it "
             "excludes zero with the other sign (or the paper shows no difference), **undecided** when it "
             "includes zero." if abl.paper_table else
             "with no paper table to compare with, **a difference the paper does not report** when the interval "
             "excludes zero, **undecided** when it includes zero.")
    lines.append(f"Seeds per setting: {', '.join(map(str, seeds)) or 'none finished yet'}. "
                 f"Each difference is against {against}, "
                 f"{ABLATIONS[table.ablation].label(abl.reference)}, on the same objects of "
                 f"{EVALUATED_ON.get(evaluation, f'the {evaluation} evaluation')} and the same "
                 "seeds, with its 95% "
                 "stratified-bootstrap interval (objects resampled within their category, and seeds): " + words)
    if seeds == [1]:
        lines[-1] += " With one seed the intervals cover the test objects only, not seed-to-seed variation."
    lines.append("")
    if comps:
        verdicts = [c.verdict for c in comps]
        order = [*WORDS, *sorted(set(verdicts) - set(WORDS))]
        lines.append(f"Of {len(comps)} comparisons: "
                     + ", ".join(f"{verdicts.count(v)} {v}" for v in order if verdicts.count(v)) + ".")
        family_words = [c.adjusted_verdict for c in comps if c.adjusted_verdict is not None]
        if family_words:
            method = next(c.method for c in comps if c.method)
            rate = "family-wise error" if method == "holm" else "false discovery rate"
            lines[-1] += (f" {multiplicity.METHOD_LABELS[method]} {scope} ({rate} {multiplicity.ALPHA:.0%}, from "
                          "each interval's bootstrap p-value): " + ", ".join(f"{family_words.count(v)} {v}" for v in order
                                                   if family_words.count(v)) + ".")
            if not multiplicity.resolvable(m, intervals.N_BOOTSTRAP):
                lines[-1] += (f" (With {m} comparisons the {intervals.N_BOOTSTRAP} replicates cannot reach Holm's "
                              "strictest bound: the adjusted verdicts are conservative.)")
        fragile = [c for c in comps if c.threshold_word == robustness.FRAGILE]
        judged = [c for c in comps if c.threshold_word is not None]
        if judged:
            lines[-1] += (f" Of {len(judged)} IoU verdicts checked at τ = "
                          + ", ".join(f"{t:g}" for t in robustness.THRESHOLDS)
                          + f" and at each model's own τ (chosen on the val split), {len(fragile)} change with τ "
                          "(**fragile**).")
        lines.append("")
        lines += [f"- {c.sentence()}" for c in comps]
        ceiling = ceiling_line(table, evaluation)
        if ceiling:
            lines += ["", ceiling]
    else:
        lines.append("Not enough finished settings to compare yet (the reference setting and one other are needed).")
    prior = prior_lines(table) if evaluation is None else []
    if prior:
        lines += ["", "Against the per-category mean grid (the category prior, IoU; the paired difference and its 95% "
                      "interval: above or below when the interval excludes zero):", *prior]
    missing = missing_settings(table)
    if missing:
        lines += ["", f"Not run yet: {', '.join(missing)}."]
    return "\n".join(lines) + "\n"
