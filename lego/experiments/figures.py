"""The figures of the tables (results/figures/<ablation>.png) and of one run (its notebook's metrics against views)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Iterable

from lego.base import atomic
from lego.experiments import extras
from lego.experiments.ablations import ABLATIONS
from lego.experiments.paper import BASELINE_LABELS, BASELINE_RULE, METRICS, PAPER_DIR, load_paper, paper_values


def save_png(fig, path: str | os.PathLike, dpi: int = 120, close: bool = True) -> Path:
    """Write a matplotlib figure atomically; close it unless close=False (a notebook still shows it)."""
    import matplotlib.pyplot as plt

    with atomic.atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi, bbox_inches="tight")
    if close:
        plt.close(fig)
    return Path(path)


# ------------------------------------------------------------------------------------ figures
def _axes_views(ax, views: Iterable[int]) -> None:
    views = sorted(set(views))
    ax.set_xscale("log")
    ax.set_xticks(views)
    ax.set_xticklabels([str(v) for v in views])
    ax.minorticks_off()
    ax.set_xlabel("evaluation views")
    ax.grid(alpha=0.3)


def table_figure(t):
    """One panel per metric against evaluation views: ours solid (± std shaded), the paper's curve dashed in
    the same colour, the baselines dotted grey. Ablations whose figure is "grid" plot against the grid value
    instead (`grid_figure`)."""
    import matplotlib.pyplot as plt

    if ABLATIONS[t.ablation].figure == "grid":
        return grid_figure(t)
    panels = extras.panels(t.ablation)
    n = len(METRICS) + len(panels)
    fig, axes = plt.subplots(1, n, figsize=(5 * n, 4))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    ours = [s for s in t.series if s.kind == "ours"]
    for ax, (metric, label) in zip(axes, METRICS):
        all_views = set(t.views)
        for i, s in enumerate(ours):
            col = colours[i % len(colours)]
            pts = [(k, c.mean, c.std) for k, c in sorted(s.cells[metric].items()) if c.mean is not None]
            if pts:
                xs, ys, sd = zip(*pts)
                ax.plot(xs, ys, "-o", color=col, ms=4, label=f"{s.label} (ours)")
                if any(v is not None for v in sd):
                    lo = [y - (d or 0) for y, d in zip(ys, sd)]
                    hi = [y + (d or 0) for y, d in zip(ys, sd)]
                    ax.fill_between(xs, lo, hi, color=col, alpha=0.15)
            pp = [(k, c.paper) for k, c in sorted(s.cells[metric].items()) if c.paper is not None]
            if pp:
                xs, ys = zip(*pp)
                ax.plot(xs, ys, "--", marker="x" if len(xs) == 1 else None, color=col, alpha=0.8,
                        label=f"{s.label} (paper)")
            all_views |= {k for k, _ in pp}
        for j, s in enumerate(x for x in t.series if x.kind == "baseline"):
            vals = [c.mean for c in s.cells[metric].values() if c.mean is not None]
            if vals:
                ax.axhline(vals[0], color="grey", ls=":" if j == 0 else "-.", lw=1.2, label=s.label)
        _axes_views(ax, all_views)
        ax.set_ylabel(label)
        ax.set_title(f"{t.title}: {label}" if metric != "block_coverage" else f"{label} (ours only)", fontsize=10)
    axes[0].legend(fontsize=7, loc="best")
    for draw, ax in zip(panels, axes[len(METRICS):]):
        draw(t, ax)
    fig.tight_layout()
    return fig


GRID_VIEWS = (1, 4, 20)  # the view counts a "grid" figure draws


def grid_figure(t):
    """Each metric against the grid value (e.g. the number of queries) at a few view counts: ours with
    seed error bars (solid), the paper's (dashed, same colour), the category prior (grey)."""
    import matplotlib.pyplot as plt

    abl = ABLATIONS[t.ablation]
    ours = {s.setting: s for s in t.series if s.kind == "ours"}
    xs = list(abl.values)
    views = [k for k in GRID_VIEWS if k in t.views]
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    fig, axes = plt.subplots(1, len(METRICS), figsize=(5 * len(METRICS), 4))
    for ax, (metric, label) in zip(axes, METRICS):
        for i, k in enumerate(views):
            col = colours[i % len(colours)]
            cells = [ours[abl.setting(v)].cells[metric].get(k) for v in xs]
            pts = [(x, c.mean, c.std or 0.0) for x, c in zip(xs, cells) if c is not None and c.mean is not None]
            if pts:
                px, py, pe = zip(*pts)
                ax.errorbar(px, py, yerr=pe, fmt="-o", ms=4, capsize=3, color=col,
                            label=f"{k} view{'s' * (k > 1)} (ours)")
            pp = [(x, c.paper) for x, c in zip(xs, cells) if c is not None and c.paper is not None]
            if pp:
                ax.plot(*zip(*pp), "--", color=col, alpha=0.8, label=f"{k} view{'s' * (k > 1)} (paper)")
        prior = next((s for s in t.series if s.kind == "baseline" and s.setting == "category_mean"), None)
        value = next((c.mean for c in (prior.cells[metric].values() if prior else []) if c.mean is not None), None)
        if value is not None:
            ax.axhline(value, color="grey", ls=":", lw=1.2, label=BASELINE_LABELS["category_mean"])
        ax.set_xscale("log", base=2)
        ax.set_xticks(xs)
        ax.set_xticklabels([str(x) for x in xs])
        ax.minorticks_off()
        ax.set_xlabel(abl.param.lower().replace("_", " "))
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        ax.set_title(f"{t.title}: {label}" if metric != "block_coverage" else f"{label} (ours only)", fontsize=10)
    axes[0].legend(fontsize=7, loc="best")
    fig.tight_layout()
    return fig


# ------------------------------------------------------------------------------------ one run (notebooks)
def run_frame(results: dict[str, Any], baselines: dict[str, Any] | None = None):
    """pandas DataFrame of one evaluation: one row per view count (IoU, F-score, block coverage), baselines below."""
    import pandas as pd

    rows = [{"views": int(k), **{metric: results["overall"][str(k)].get(metric) for metric, _ in METRICS}}
            for k in results["views"]]
    for name, rules in (baselines or {}).items():
        b = rules.get(BASELINE_RULE, {})
        rows.append({"views": BASELINE_LABELS.get(name, name), "iou": b.get("iou"), "fscore": b.get("fscore")})
    return pd.DataFrame(rows).set_index("views")


def run_figure(ablation: str, value: Any, results: dict[str, Any], baselines: dict[str, Any] | None = None,
               paper_dir: str | os.PathLike | None = None):
    """One run's IoU, F-score and block coverage against views, the paper's curve for the same setting dashed."""
    import matplotlib.pyplot as plt

    abl = ABLATIONS[ablation]
    paper = load_paper(paper_dir or PAPER_DIR)
    model, setting = ABLATIONS[ablation].paper_series(value)
    views = [int(k) for k in results["views"]]
    fig, axes = plt.subplots(1, len(METRICS), figsize=(4.5 * len(METRICS), 3.5))
    for ax, (metric, label) in zip(axes, METRICS):
        ys = [results["overall"][str(k)].get(metric) for k in views]
        if all(y is None for y in ys):  # e.g. block coverage of a naive scheme (no parts)
            ax.text(0.5, 0.5, f"no {label} for this model", ha="center", va="center", transform=ax.transAxes)
            ax.set_axis_off()
            continue
        ax.plot(views, ys, "-o", ms=4, label=f"{ABLATIONS[ablation].label(value)} (ours)")
        pv = paper_values(paper, abl.paper_table, model, setting, metric)
        if pv:
            ax.plot(sorted(pv), [pv[k] for k in sorted(pv)], "--", color="C0", marker="x" if len(pv) == 1 else None,
                    alpha=0.8, label="paper")
        for j, (name, rules) in enumerate((baselines or {}).items()):
            b = rules.get(BASELINE_RULE, {}).get(metric)
            if b is not None:
                ax.axhline(b, color="grey", ls=":" if j == 0 else "-.", lw=1.2, label=BASELINE_LABELS.get(name, name))
        _axes_views(ax, set(views) | set(pv))
        ax.set_ylabel(label)
    axes[0].legend(fontsize=7)
    fig.suptitle(f"{abl.title}: {ABLATIONS[ablation].label(value)}", fontsize=10)
    fig.tight_layout()
    return fig


def profile_figure(profiles: dict[str, Any], *, title: str, metric: str = "IoU", thresholds=None):
    """Performance profiles (`lego.experiments.distributions.performance_profile`): for each setting, the share of
    its (seed, object) scores above each threshold. profiles: {label: scores (seeds, objects)}. A curve above
    another everywhere beats it on every quantile of the objects, not only on average."""
    import matplotlib.pyplot as plt

    from lego.experiments.distributions import PROFILE_THRESHOLDS, performance_profile

    t = PROFILE_THRESHOLDS if thresholds is None else thresholds
    fig, ax = plt.subplots(figsize=(5.5, 4))
    for label, scores in profiles.items():
        ax.plot(t, performance_profile(scores, t), label=label)
    ax.set_xlabel(f"{metric} threshold t")
    ax.set_ylabel(f"share of test objects with {metric} > t")
    ax.set_xlim(t[0], t[-1])
    ax.set_ylim(0, 1.01)
    ax.grid(alpha=0.3)
    ax.set_title(title)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig
