"""Generic extras an ablation may declare (`extras:` of its experiment-file entry): what a run measures beyond the
metrics by views, the tables the collector adds for it, and its figures. No extra names an ablation: each works
for any entry that lists it.

    parameter_counts  each run counts its parameters (this preset and paper-m); a parameter-count table
    difference        the second arm minus the first, per view, beside the paper's Difference column
    inference_cost    each run times one forward pass; a cost table and a bar panel in the table's figure
    per_category      the single-view table per category (the paper's per-category table) and its figure

An extra is an `Extra` with up to four hooks; `measure(name, model, cfg)` and `build(table, paper)` run those an
ablation declares.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

from lego.experiments import measure as run_measures
from lego.experiments.ablations import ABLATIONS
from lego.experiments.paper import BASELINE_LABELS, CATEGORY_ORDER, METRICS, paper_values
from lego.experiments.table_formats import _count, _pm
from lego.experiments.table_model import Cell, baseline_series, difference_series


@dataclass(frozen=True)
class Extra:
    measure: Callable[[Any, Any], dict[str, Any]] | None = None  # (model, cfg) -> {key: value} for metrics["extra"]
    table: Callable[[Any, list[dict]], None] | None = None  # (table, paper) -> adds extras/notes/series to it
    panel: Callable[[Any, Any], None] | None = None  # (table, axes) -> draws one more panel of the table's figure
    figures: Callable[[Any], dict[str, Any]] | None = None  # table -> {file stem: figure} of its own


def _extra_row(t, value, metric: str, **fields) -> dict[str, Any]:
    """One row of an extra table's CSV: the metric, the series label and setting of `value`, then `fields`."""
    abl = ABLATIONS[t.ablation]
    return {"metric": metric, "series": abl.label(value), "setting": abl.setting(value), **fields}


# ------------------------------------------------------------------------------------ parameter_counts
def _parameter_table(t, paper: list[dict]) -> None:
    abl = ABLATIONS[t.ablation]
    header = ["setting", "parameters (ours, this preset)", "parameters (ours at paper-m)", "parameters (paper)"]
    rows = []
    for value, g in t.groups.items():
        model, setting = abl.paper_series(value)
        paper_p = paper_values(paper, abl.paper_table, model, setting, "params", "").get(None)
        run_p, _, _ = g.extra("param_counts", "run", "total")
        m_p, _, _ = g.extra("param_counts", "paper_m", "total")
        rows.append([abl.label(value), _count(run_p, g.status), _count(m_p, g.status), _count(paper_p, "–")])
        for metric, v, pv in (("params_run", run_p, None), ("params_paper_m", m_p, paper_p)):
            t.csv_extra.append(_extra_row(t, value, metric, ours_mean=v, paper=pv,
                                          status="ok" if v is not None else g.status))
    t.extras.append(("Parameter counts (a shared layer counted once)", header, rows))
    depths = sorted({(r["config"].get("n_enc_layers"), r["config"].get("n_dec_layers"))
                     for g in t.groups.values() for r in g.runs if r.get("config")})
    if depths:  # what the runs were trained with (read from their configs)
        shown = " and ".join(f"{e} encoder + {d} decoder layers" for e, d in depths)
        t.notes.append(f"The arms' depth in these runs: {shown}; the shared arm defines one layer on each side "
                       "and applies it that many times. The paper shares all 8 + 8 layers of -M (168M -> 30.6M "
                       "parameters); this entry's `overrides` in config/config.yaml set the depth this checkout "
                       "trains, because at the shared setup's 2 + 1 layers sharing would leave the decoder alone.")


# ------------------------------------------------------------------------------------ difference
def _difference_table(t, paper: list[dict]) -> None:
    ours = [s for s in t.series if s.kind == "ours"]
    t.series.append(difference_series(ours[0], ours[1], paper, ABLATIONS[t.ablation].paper_table))


# ------------------------------------------------------------------------------------ inference_cost
def _inference_measure(model, cfg) -> dict[str, Any]:
    return {"inference": run_measures.inference_cost(model, cfg, views=4, batch=4)}


def _inference_table(t, paper: list[dict]) -> None:
    abl = ABLATIONS[t.ablation]
    header = ["scheme", "forward time, ms (median)", "peak memory, MB", "batch x views", "device"]
    rows = []
    for value, g in t.groups.items():
        tm, ts, _ = g.extra("inference", "time_ms_median")
        mm, ms, _ = g.extra("inference", "peak_memory_mb")
        inf = (g.runs[0].get("extra", {}).get("inference") if g.runs else None) or {}
        shape = f"{inf['batch']} x {inf['views']}" if inf else ""
        rows.append([abl.label(value), _pm(tm, ts, 1, g.status), _pm(mm, ms, 1, g.status), shape,
                     inf.get("device", "")])
        for metric, v, s in (("time_ms", tm, ts), ("peak_memory_mb", mm, ms)):
            t.csv_extra.append(_extra_row(t, value, metric, ours_mean=v, ours_std=s,
                                          status="ok" if v is not None else g.status))
    method = next((g.runs[0].get("extra", {}).get("inference", {}).get("memory_method")
                   for g in t.groups.values() if g.runs), None)
    t.extras.append(("Inference cost of one forward pass on a fixed batch (random images; the paper reports "
                     "none)", header, rows))
    if method:
        t.notes.append(f"Memory: {method}.")


def _inference_panel(t, ax) -> None:
    import matplotlib.pyplot as plt

    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    names, times, mems = [], [], []
    for value, g in t.groups.items():
        names.append(ABLATIONS[t.ablation].label(value))
        times.append(g.extra("inference", "time_ms_median")[0] or 0.0)
        mems.append(g.extra("inference", "peak_memory_mb")[0])
    bars = ax.bar(names, times, color=colours[: len(names)])
    for b, m in zip(bars, mems):
        if m is not None:
            ax.annotate(f"{m:.0f} MB", (b.get_x() + b.get_width() / 2, b.get_height()), ha="center",
                        va="bottom", fontsize=8)
    positive = [x for x in times if x > 0]
    if positive and max(positive) > 20 * min(positive):  # the autoregressive scheme dwarfs the others
        ax.set_yscale("log")
    ax.set_ylabel("forward time, ms (peak memory on the bars)")
    ax.set_title("inference cost per scheme (ours)", fontsize=10)
    ax.tick_params(axis="x", labelsize=8)


# ------------------------------------------------------------------------------------ per_category
SINGLE_VIEW_PER_CATEGORY = "comparison_single_view"  # the paper's per-category table (single view)


def _per_category_table(t, paper: list[dict]) -> None:
    abl = ABLATIONS[t.ablation]
    groups = t.groups
    cats = sorted({c for g in groups.values() for m in g.runs for c in (m.get("per_category", {}).get("1") or {})},
                  key=lambda c: (CATEGORY_ORDER.index(c) if c in CATEGORY_ORDER else 99, c))
    header = ["category"] + [f"{abl.label(v)} {label}" for v in groups for _, label in METRICS] \
        + [f"{BASELINE_LABELS[b]} {label}" for b in BASELINE_LABELS for _, label in METRICS]
    rows = []
    for cat in cats + ["overall"]:
        row = [cat]
        for value, g in groups.items():
            model, _ = abl.paper_series(value)
            for metric, _ in METRICS:
                mean, std, n = g.stat(metric, 1, None if cat == "overall" else cat)
                pv = paper_values(paper, SINGLE_VIEW_PER_CATEGORY, model, "", metric, cat).get(1)
                missing = "missing" if g.status == "ok" else g.status
                cell = Cell(mean, std, n, missing if mean is None else "ok", pv)
                row.append(cell.text())
                t.csv_extra.append(_extra_row(t, value, metric, views=1, category=cat, ours_mean=mean,
                                              ours_std=std, n_seeds=n, status=cell.status, paper=pv,
                                              table="single_view_per_category"))
        for s in baseline_series(groups, [1], None if cat == "overall" else cat):
            for metric, _ in METRICS:
                c = s.cells[metric][1]
                row.append(c.text())
                t.csv_extra.append({"metric": metric, "series": s.label, "setting": s.setting, "views": 1,
                                    "category": cat, "ours_mean": c.mean, "status": "baseline",
                                    "table": "single_view_per_category"})
        rows.append(row)
    t.extras.append(("Single view, per category (the paper's per-category table; ours (paper))", header, rows))
    t.images.append(("per category", f"{t.ablation}_categories.png"))


def _per_category_figures(t) -> dict[str, Any]:
    return {f"{t.ablation}_categories": categories_figure(t)}


def categories_figure(t):
    """per_category: single-view IoU per category, ours solid and the paper hatched, per model."""
    import matplotlib.pyplot as plt
    import numpy as np

    paper = t.csv_extra
    cats = [c for c in CATEGORY_ORDER if any(r.get("category") == c for r in paper)]
    cats += sorted({r["category"] for r in paper if r.get("category") and r["category"] not in cats
                    and r["category"] != "overall"}) + ["overall"]
    fig, ax = plt.subplots(figsize=(12, 3.8))
    models = [ABLATIONS[t.ablation].label(v) for v in t.groups]
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    w = 0.8 / (2 * len(models))
    x = np.arange(len(cats))
    for i, model in enumerate(models):
        ours = {r["category"]: r for r in paper if r.get("series") == model and r["metric"] == "iou"}
        o = [ours.get(c, {}).get("ours_mean") or 0.0 for c in cats]
        p = [ours.get(c, {}).get("paper") or 0.0 for c in cats]
        ax.bar(x + (2 * i) * w - 0.4 + w / 2, o, w, color=colours[i], label=f"{model} (ours)")
        ax.bar(x + (2 * i + 1) * w - 0.4 + w / 2, p, w, color=colours[i], alpha=0.35, hatch="//",
               label=f"{model} (paper)")
    base = {r["category"]: r.get("ours_mean") for r in paper if r.get("setting") == "category_mean"
            and r["metric"] == "iou"}
    ax.scatter(x, [base.get(c) if base.get(c) is not None else np.nan for c in cats], color="k", marker="_", s=300,
               label=BASELINE_LABELS["category_mean"], zorder=3)
    ax.set_xticks(x)
    ax.set_xticklabels(cats, rotation=30, ha="right", fontsize=8)
    ax.set_ylabel("IoU, 1 view")
    ax.set_title("Single-view IoU per category", fontsize=10)
    ax.legend(fontsize=7, ncol=3)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    return fig


EXTRAS: dict[str, Extra] = {
    "parameter_counts": Extra(measure=lambda model, cfg: {"param_counts": run_measures.parameter_counts(cfg)},
                              table=_parameter_table),
    "difference": Extra(table=_difference_table),
    "inference_cost": Extra(measure=_inference_measure, table=_inference_table, panel=_inference_panel),
    "per_category": Extra(table=_per_category_table, figures=_per_category_figures),
}


def of(ablation: str) -> list[Extra]:
    return [EXTRAS[name] for name in ABLATIONS[ablation].extras]


def measure(ablation: str, model, cfg) -> dict[str, Any]:
    """What one run of `ablation` measures beyond the metrics by views (its metrics.json's "extra")."""
    out: dict[str, Any] = {}
    for e in of(ablation):
        if e.measure is not None:
            out.update(e.measure(model, cfg))
    return out


def build(t, paper: list[dict]) -> None:
    """Add the declared extras' tables, series and notes to the table `t`."""
    for e in of(t.ablation):
        if e.table is not None:
            e.table(t, paper)


def panels(ablation: str) -> list[Callable]:
    return [e.panel for e in of(ablation) if e.panel is not None]


def figures(t) -> dict[str, Any]:
    """{file stem: figure} of the extras' own figures (results/figures/<stem>.png)."""
    out: dict[str, Any] = {}
    for e in of(t.ablation):
        if e.figures is not None:
            out.update(e.figures(t))
    return out
