"""Several draws of the training data, pooled on the confirmation test set.

A sweep's seeds vary initialisation, batch order and augmentation; its dataset is one draw of the generator
(dataset seed 0, `lego.data.synth.DEVELOPMENT_SEED`), so every verdict of `results/tables.md` is conditional on that
draw. A sweep on another draw (`python -m lego sweep --data data/synthetic-small-draw2`, dataset seed 2, results in
`results/small-synthetic-small-draw2/`) trains every model again on data drawn with seed 2 and scores it on the same
confirmation test set: the only test objects the draws share, so the only place where a difference pairs objects
across draws.

Pooled, a difference is the mean over draws of each draw's mean over its seeds of the paired per-object difference,
and its interval is a hierarchical bootstrap that resamples the three sources of spread in turn: the draws (with
replacement), the seeds within each drawn draw (with replacement), and the test objects within each category (the
same object weights for every draw and seed, as they are the same objects). The verdict words are those of
`lego.experiments.intervals.verdict`, adjusted over the family by Holm like every other family of claims.

With D draws the draw resampling has only a few outcomes (2 draws: 3 multisets), so a pooled 95% interval spans at
least the two draws' own means: a finding survives pooling only when every draw shows it. How much each source
contributes is the standard deviation of the replicates when only that source is resampled (`spread`): where the
draws dominate, more draws (not more seeds) would narrow the interval.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lego.data.synth import DEVELOPMENT_SEED
from lego.experiments import intervals
from lego.experiments.ablations import ABLATIONS
from lego.experiments.intervals import BOOTSTRAP_SEED, LEVEL, N_BOOTSTRAP, Interval

SOURCES = ("draws", "seeds", "objects")  # what a pooled replicate resamples, outermost first


def draw_folders(results: Path, preset: str | None) -> dict[int, Path]:
    """{dataset seed: results folder} of every draw of the training data swept under `results`: the committed one
    (DEVELOPMENT_SEED, `results` itself) and each results/<preset>-synthetic-<size>-drawN that holds run folders
    (`lego.experiments.plan.default_results` names them so)."""
    out = {DEVELOPMENT_SEED: Path(results)}
    pattern = re.compile(rf"{re.escape(preset or '')}-synthetic-(tiny|small)-draw([0-9]+)" if preset
                         else r"[a-z0-9-]+?-synthetic-(tiny|small)-draw([0-9]+)")
    for folder in sorted(Path(results).glob("*-synthetic-*-draw*")):
        match = pattern.fullmatch(folder.name)
        if match and folder.is_dir() and any(folder.glob("*/*/metrics.json")):
            out[int(match.group(2))] = folder
    return out


def cells(tables_by_draw: dict, ablation: str, value, evaluation: str) -> dict[tuple[int, int], "pd.DataFrame"]:  # noqa: F821
    """{(draw, seed): per-object frame on `evaluation`} of one setting of an ablation over every draw's tables
    ({draw: {ablation: Table}})."""
    from lego.experiments.discussion import per_object_by_seed

    out = {}
    for draw, tables in sorted(tables_by_draw.items()):
        table = tables.get(ablation)
        group = table.groups.get(value) if table is not None else None
        frames = per_object_by_seed(table, group, evaluation) if group is not None and group.runs else None
        out.update({(draw, seed): f for seed, f in (frames or {}).items()})
    return out


def pooled_replicates(d: np.ndarray, strata: np.ndarray, draws: np.ndarray, *, n: int = N_BOOTSTRAP,
                      seed: int = BOOTSTRAP_SEED, resample: tuple[str, ...] = SOURCES) -> np.ndarray:
    """d (cells, objects) of paired differences, strata (objects,), draws (cells,) the draw of each (draw, seed)
    cell -> the pooled mean in each of n replicates (n,): the objects drawn within their stratum, then in each draw
    its seeds, then the draws (module docstring); a source left out of `resample` is kept as it is."""
    n_cells, n_objects = d.shape
    rng = np.random.default_rng(seed)
    weights = intervals.object_weights(rng, strata, n, resample=resample)  # (replicates, objects)
    per_cell = weights @ d.T / n_objects  # (replicates, cells)
    draw_means = []
    for draw in np.unique(draws):
        members = np.flatnonzero(draws == draw)
        pick = (members[rng.integers(0, len(members), size=(n, len(members)))] if "seeds" in resample
                else np.broadcast_to(members, (n, len(members))))  # (replicates, the draw's seeds)
        draw_means.append(np.take_along_axis(per_cell, pick, axis=1).mean(axis=1))
    draw_means = np.stack(draw_means, axis=1)  # (replicates, draws)
    n_draws = draw_means.shape[1]
    pick = (rng.integers(0, n_draws, size=(n, n_draws)) if "draws" in resample
            else np.broadcast_to(np.arange(n_draws), (n, n_draws)))
    return np.take_along_axis(draw_means, pick, axis=1).mean(axis=1)  # (replicates,)


def pooled_mean(d: np.ndarray, draws: np.ndarray) -> float:
    """The mean over draws of each draw's mean over its cells (every draw weighs the same, whatever its seeds)."""
    return float(np.mean([d[draws == draw].mean() for draw in np.unique(draws)]))


def pooled_interval(d: np.ndarray, strata: np.ndarray, draws: np.ndarray, *, n: int = N_BOOTSTRAP,
                    level: float = LEVEL, seed: int = BOOTSTRAP_SEED) -> Interval | None:
    """The pooled difference, its percentile interval and bootstrap p-value (`pooled_replicates`); n_seeds counts
    the (draw, seed) cells. None when d is empty."""
    if d.size == 0:
        return None
    stats = pooled_replicates(d, strata, draws, n=n, seed=seed)
    alpha = (1 - level) / 2
    low, high = np.quantile(stats, [alpha, 1 - alpha])
    return Interval(pooled_mean(d, draws), float(low), float(high), d.shape[1], d.shape[0],
                    intervals.bootstrap_p_value(stats))


def spread(d: np.ndarray, strata: np.ndarray, draws: np.ndarray, *, n: int = N_BOOTSTRAP,
           seed: int = BOOTSTRAP_SEED) -> dict[str, float]:
    """{source: the standard deviation of the pooled replicates when only that source is resampled, "total": when
    all are}: how much of the interval's spread each source of variation contributes."""
    out = {s: float(np.std(pooled_replicates(d, strata, draws, n=n, seed=seed, resample=(s,)))) for s in SOURCES}
    out["total"] = float(np.std(pooled_replicates(d, strata, draws, n=n, seed=seed)))
    return out


@dataclass(frozen=True)
class Pooled:
    """One comparison of the paper's family on the confirmation set: pooled over the draws (`comparison`, whose
    interval is the pooled one and whose adjusted p-value is the family's), and per draw."""
    ablation: str
    comparison: "Comparison"  # noqa: F821 (lego.experiments.discussion)
    by_draw: dict  # {draw: Interval | None} over that draw's seeds (objects and seeds resampled)
    spread: dict  # `spread`


def pooled_comparisons(tables_by_draw: dict, evaluation: str, method: str = "holm") -> list[Pooled]:
    """Every comparison of the first draw's tables (`discussion.claims`: each setting against its ablation's
    reference, IoU and F-score at each comparison view count) on `evaluation`'s per-object files, per draw and pooled;
    the pooled p-values adjusted together by `method` (`discussion.adjusted`)."""
    from lego.experiments.discussion import Comparison, adjusted, claims

    out = []
    for name, table in tables_by_draw[min(tables_by_draw)].items():
        ref, settings = claims(table)
        if ref is None:
            continue
        ref_cells = cells(tables_by_draw, name, ABLATIONS[name].reference, evaluation)
        for value, s, claimed in settings:
            setting_cells = cells(tables_by_draw, name, value, evaluation)
            keys = sorted(set(setting_cells) & set(ref_cells))
            for metric, k, paper in claimed:
                d, strata = intervals.paired_differences(setting_cells, ref_cells, metric, k)  # (cells, objects)
                draw_of = np.array([draw for draw, _ in keys]) if d.size else np.zeros(0, dtype=int)
                by_draw = {draw: intervals.stratified_bootstrap(d[draw_of == draw], strata)
                           for draw in sorted(set(draw_of.tolist()))}
                comparison = Comparison(s.label, ref.label, metric, k, pooled_interval(d, strata, draw_of), paper)
                out.append(Pooled(name, comparison, by_draw, spread(d, strata, draw_of) if d.size else {}))
    family = adjusted([p.comparison for p in out], method)
    return [Pooled(p.ablation, c, p.by_draw, p.spread) for p, c in zip(out, family)]


def markdown_lines(pooled: list[Pooled], folders: dict[int, Path], root: Path) -> list[str]:
    """The section of results/confirmation.md on the draws: each draw's and the pooled verdict counts, then every
    comparison per draw and pooled, with the spread each source contributes."""
    from lego.experiments.confirmation_report import counts
    from lego.experiments.discussion import LABELS

    draws = sorted({draw for p in pooled for draw in p.by_draw})
    if len(draws) < 2:
        return []
    seeds = {draw: max((p.by_draw[draw].n_seeds for p in pooled if p.by_draw.get(draw)), default=0) for draw in draws}
    where = ", ".join(f"draw {draw}: `{_relative(folders[draw], root)}/` ({seeds[draw]} seed{'s' * (seeds[draw] > 1)})"
                      for draw in draws)
    lines = ["## Pooled over draws of the training data", "",
             f"The same sweep on {len(draws)} draws of the training data (the dataset seed; {where}), every model scored "
             "on this confirmation set. A pooled difference is the mean over draws of each draw's mean over its "
             "seeds; its 95% interval resamples the draws, the seeds within each draw and the objects within each "
             f"category (`lego.experiments.draws`). With {len(draws)} draws the interval spans at least the draws' own "
             "means: a finding survives only where every draw shows it.", "",
             "| verdicts from | per claim | Holm over the family |", "|---|---:|---:|"]
    for draw in draws:
        words = [intervals.verdict(p.by_draw[draw], p.comparison.paper) if p.by_draw.get(draw) else None for p in pooled]
        lines.append(f"| draw {draw} alone ({seeds[draw]} seed{'s' * (seeds[draw] > 1)}) | {counts(words)} | — |")
    lines.append(f"| pooled over the {len(draws)} draws | {counts(p.comparison.verdict for p in pooled)} | "
                 f"{counts(p.comparison.adjusted_verdict for p in pooled)} |")
    sd = {s: np.median([p.spread[s] for p in pooled if p.spread]) for s in (*SOURCES, "total")}
    lines += ["", "Where the spread comes from (the median over comparisons of the standard deviation of the pooled "
              "replicates when only that source is resampled): "
              + ", ".join(f"{s} {sd[s]:.4f}" for s in SOURCES) + f"; all together {sd['total']:.4f}.", "",
              "| comparison | paper | " + " | ".join(f"draw {draw}" for draw in draws)
              + " | pooled | verdict (Holm) | SD draws / seeds / objects |",
              "|---|---:|" + "---:|" * len(draws) + "---:|---|---:|"]
    for p in pooled:
        c = p.comparison
        label = (f"{p.ablation}: {c.setting} − {c.reference}, {LABELS.get(c.metric, c.metric)} at {c.views} "
                 f"view{'s' * (c.views > 1)}")
        paper = "—" if c.paper is None else f"{c.paper:+.3f}"
        per_draw = " | ".join(p.by_draw[draw].text() if p.by_draw.get(draw) else "—" for draw in draws)
        pooled_text = c.interval.text() if c.interval else "—"
        sources = " / ".join(f"{p.spread[s]:.4f}" for s in SOURCES) if p.spread else "—"
        lines.append(f"| {label} | {paper} | {per_draw} | {pooled_text} | {c.verdict} ({c.adjusted_verdict}) | "
                     f"{sources} |")
    return lines + [""]


def _relative(path: Path, root: Path) -> str:
    try:
        return str(Path(path).relative_to(Path(root).parent))
    except ValueError:
        return str(path)
