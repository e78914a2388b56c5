"""The development split beside the confirmation test set: what `results/confirmation.md` opens with.

The verdicts of `results/tables.md` were read on the development split (the test split the recipe was tuned on);
the confirmation test set (`lego.experiments.confirmation`) was seen by no choice. This module puts the two side by
side: the verdict counts of each (per claim and adjusted over the family), every comparison whose verdict differs,
and each setting's mean on both, so that a reader sees which findings survive a fresh test set.
"""

from __future__ import annotations

from typing import Iterable

import numpy as np

from lego.experiments import discussion
from lego.experiments.ablations import ABLATIONS
from lego.experiments.intervals import WORDS

DEVELOPMENT = "development split"
CONFIRMATION = "confirmation set"


def _key(ablation: str, c: discussion.Comparison) -> tuple:
    return ablation, c.setting, c.reference, c.metric, c.views


def paired(development: discussion.Family, confirmation: discussion.Family) -> list[tuple[str, discussion.Comparison, discussion.Comparison]]:
    """[(ablation, development comparison, confirmation comparison)] of every comparison both families hold, in the
    confirmation family's order."""
    dev = {_key(a, c): c for a, cs in development.comparisons.items() for c in cs}
    return [(a, dev[_key(a, c)], c) for a, cs in confirmation.comparisons.items() for c in cs
            if _key(a, c) in dev]


def counts(words: Iterable[str | None]) -> str:
    """"reproduced / contradicted / undecided" counts of verdict words (None left out)."""
    words = [w for w in words if w is not None]
    return " / ".join(str(words.count(w)) for w in WORDS)


def _verdict(c: discussion.Comparison) -> str:
    if c.interval is None:
        return "no interval"
    adjusted = c.adjusted_verdict
    return f"{c.interval.text()} {c.verdict}" + (f" (family: {adjusted})" if adjusted is not None else "")


def _label(ablation: str, c: discussion.Comparison) -> str:
    metric = discussion.LABELS.get(c.metric, c.metric)
    return f"{ablation}: {c.setting} − {c.reference}, {metric} at {c.views} view{'s' * (c.views > 1)}"


def verdict_lines(pairs) -> list[str]:
    """The verdict counts on both test sets and the comparisons whose verdict (per claim or adjusted) differs."""
    lines = ["## The development split against the confirmation set", "",
             f"{len(pairs)} comparisons judged on both (the same models, the same seeds; the confirmation set's "
             "objects are new). Counts are reproduced / contradicted / undecided:", "",
             "| test set | per claim | adjusted over the family |", "|---|---:|---:|"]
    for name, side in ((DEVELOPMENT, 1), (CONFIRMATION, 2)):
        comps = [p[side] for p in pairs]
        lines.append(f"| {name} | {counts(c.verdict for c in comps)} | {counts(c.adjusted_verdict for c in comps)} |")
    changed = [(a, d, c) for a, d, c in pairs if (d.verdict, d.adjusted_verdict) != (c.verdict, c.adjusted_verdict)]
    lines += ["", f"Verdicts that differ between the two ({len(changed)} of {len(pairs)}; the difference and its 95% "
              "interval, then the per-claim verdict and the family's):", ""]
    if changed:
        lines += [f"| comparison | {DEVELOPMENT} | {CONFIRMATION} |", "|---|---|---|"]
        lines += [f"| {_label(a, c)} | {_verdict(d)} | {_verdict(c)} |" for a, d, c in changed]
    else:
        lines.append("None: every verdict reads the same on both test sets.")
    return lines + [""]


def _seed_means(frames: dict | None, views: int, metric: str) -> list[float]:
    if not frames:
        return []
    out = []
    for f in frames.values():
        scores = f.loc[f["views"] == views, metric].to_numpy(dtype=float)
        if scores.size:
            out.append(float(np.nanmean(scores)))
    return out


def _mean_text(values: list[float]) -> str:
    if not values:
        return "—"
    sd = f" ± {np.std(values, ddof=1):.3f}" if len(values) > 1 else ""
    return f"{np.mean(values):.3f}{sd} ({len(values)})"


def mean_lines(tables, evaluation: str) -> list[str]:
    """Each setting's mean IoU over its seeds (± their standard deviation; the seed count in brackets) at each view
    count of its table, on the development split and on the confirmation set."""
    lines = ["## Each setting on both test sets", "",
             "IoU (τ = 0.3): the mean over seeds of each seed's mean over its test objects (sample-weighted: the class "
             "mean where every category has as many test objects, as in our synthetic sets), ± the standard deviation "
             "over seeds, (seeds).", "",
             f"| ablation | setting | views | {DEVELOPMENT} | {CONFIRMATION} |", "|---|---|---:|---:|---:|"]
    for t in tables:
        abl = ABLATIONS[t.ablation]
        for value, group in t.groups.items():
            if not group.runs:
                continue
            dev_frames = discussion.per_object_by_seed(t, group)
            conf_frames = discussion.per_object_by_seed(t, group, evaluation)
            for views in t.views:
                dev, conf = _seed_means(dev_frames, views, "iou"), _seed_means(conf_frames, views, "iou")
                if dev or conf:
                    lines.append(f"| {t.ablation} | {abl.label(value)} | {views} | {_mean_text(dev)} | "
                                 f"{_mean_text(conf)} |")
    return lines + [""]
