"""The tables: results/<ablation>.csv, .md and .tex built only from the run folders, with the paper's
numbers beside ours, and one figure per table under results/figures/.

Inputs: results/<ablation>/<run-id>/metrics.json (written by the ablation notebooks, see
`lego.experiments.measure.run_metrics`) and status.json (a failed run), plus the paper's tables transcribed in
lego/experiments/paper_tables/*.csv (tidy: table, model, setting, views, category, metric, value).

Per table cell: our mean over the seeds of one setting (± the sample standard deviation when there
are several), and the paper's value. A setting with no finished run is marked `missing`, or
`failed` when its run failed. The trivial baselines (lego.jobs.baselines: the mean training grid and
the per-category mean grid, each thresholded where it scores best on the training split) are
scored on the same test split and shown as extra rows or columns. "Overall" numbers are the
sample-weighted means over the test objects, as Pix2Vox and the paper report them.
"""

from __future__ import annotations

import math
import os
import statistics
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

from lego.base import atomic
from lego.experiments import discussion, plan
from lego.experiments.figures import categories_figure, profile_figure, save_png, table_figure
from lego.experiments.paper import (BASELINE_LABELS, BASELINE_RULE, CATEGORY_ORDER, METRICS, PAPER_DIR,  # noqa: F401
                                   load_paper, paper_values)  # (re-exported: notebooks and tests read them here)
from lego.experiments.table_formats import _count, _pm, fmt, to_csv, to_markdown, to_tex  # noqa: F401
from lego.experiments.ablations import ABLATIONS, SHARING_DEPTH, parse_names
from lego.base.atomic import read_json
from lego.base.errors import UsageError
from lego.compute.fingerprint import short_hash
from lego.base.views import DEFAULT_VIEWS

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


def scan_runs(results_dir: Path, ablation: str, *, check_models: bool = True) -> tuple[list[dict], list[dict], list[dict]]:
    """(metrics.json of finished runs, status.json of failed runs without metrics, metrics.json of stale runs)
    under results/<ablation>/. A finished run is stale when its model is not the one this checkout would
    train (other training code, data or preset definition: `lego.experiments.plan.current_model_key`); `lego sweep` retrains
    those, and the tables leave them out instead of mixing two recipes. Unchecked where the dataset is absent."""
    finished, failed, stale = [], [], []
    folder = results_dir / ablation
    if not folder.is_dir():
        return finished, failed, stale
    for run_dir in sorted(p for p in folder.iterdir() if p.is_dir()):
        m = read_json(run_dir / "metrics.json")
        if m is not None and m.get("ablation") == ablation and "overall" in m:
            key = plan.current_model_key(m) if check_models else None
            if key is not None and (m.get("model") or {}).get("key") != key:
                stale.append(m)
            else:
                finished.append(m)
            continue
        st = read_json(run_dir / "status.json")
        if st is not None and st.get("status") == "failed":
            failed.append(st)
    return finished, failed, stale


def presets_found(results_dir: Path) -> set[str]:
    found = set()
    for name in ABLATIONS:
        for m in scan_runs(results_dir, name, check_models=False)[0]:
            found.add(m.get("params", {}).get("PRESET", m.get("preset")))
    return found


def group_runs(ablation: str, finished: list[dict], failed: list[dict], preset: str | None) -> dict[Any, Group]:
    """One Group per grid value. Runs of another preset are ignored; if one value has runs of several
    parameter sets (another dataset or view list), the set with the most seeds (then the newest) wins."""
    abl = ABLATIONS[ablation]
    groups = {v: Group(v) for v in abl.values}

    def mine(params: dict) -> bool:
        return preset is None or params.get("PRESET") == preset

    by_key: dict[tuple, list[dict]] = {}
    for m in finished:
        p = m.get("params", {})
        if not mine(p) or p.get(abl.param) not in groups:
            continue
        rest = {k: v for k, v in p.items() if k != "SEED"}
        by_key.setdefault((p[abl.param], short_hash(rest)), []).append(m)
    for value in groups:
        candidates = [runs for (v, _), runs in by_key.items() if v == value]
        if candidates:
            best = max(candidates, key=lambda rs: (len({r.get("seed") for r in rs}),
                                                   max(r.get("finished", "") for r in rs)))
            groups[value].runs = sorted(best, key=lambda r: r.get("seed", 0))
    for st in failed:
        p = st.get("params", {})
        if mine(p) and p.get(abl.param) in groups:
            groups[p[abl.param]].failed.append(st)
    return groups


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


def ours_series(ablation: str, groups: dict[Any, Group], paper: list[dict], views: list[int]) -> list[Series]:
    abl = ABLATIONS[ablation]
    out = []
    for value, g in groups.items():
        model, setting = ABLATIONS[ablation].paper_series(value)
        cells: dict[str, dict[int, Cell]] = {}
        for metric, _ in METRICS:
            pv = paper_values(paper, abl.paper_table, model, setting, metric)
            row = {}
            for k in views:
                mean, std, n = g.stat(metric, k)
                if ablation == "main_results" and value == "s" and k != 1 and mean is None:
                    row[k] = Cell(None, None, 0, "derived", pv.get(k))  # -S is a single-view model
                    continue
                if metric == "block_coverage" and mean is None and not has_parts(ablation, value):
                    row[k] = Cell(None, None, 0, "n/a", None)  # a naive scheme: no parts, nothing to cover
                    continue
                missing = "missing" if g.status == "ok" else g.status  # e.g. a view count that was not evaluated
                row[k] = Cell(mean, std, n, missing if mean is None else "ok", pv.get(k))
            cells[metric] = row
        out.append(Series(ABLATIONS[ablation].label(value), "ours", cells, ABLATIONS[ablation].setting(value)))
    return out


def has_parts(ablation: str, value) -> bool:
    """Whether the setting's model is built from parts (z, y, x blocks: scheme lego); the naive schemes are not."""
    return plan.ablation_config(ablation, "tiny", value).scheme == "lego"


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


def table_views(groups: dict[Any, Group], paper: list[dict], table: str) -> list[int]:
    """The paper's view counts for the table plus any other count we evaluated."""
    ours = {int(k) for g in groups.values() for m in g.runs for k in m.get("views", [])}
    theirs = {r["views"] for r in paper if r["table"] == table and r["views"] is not None}
    return sorted(ours | theirs) or list(DEFAULT_VIEWS)


def _extra_row(ablation: str, value, metric: str, **fields) -> dict[str, Any]:
    """One row of an extra table's CSV: the metric, the series label and setting of `value`, then `fields`."""
    abl = ABLATIONS[ablation]
    return {"metric": metric, "series": abl.label(value), "setting": abl.setting(value), **fields}


def build_table(ablation: str, results_dir: Path, paper: list[dict], preset: str | None) -> Table:
    abl = ABLATIONS[ablation]
    finished, failed, stale = scan_runs(results_dir, ablation)
    groups = group_runs(ablation, finished, failed, preset)
    views = table_views(groups, paper, abl.paper_table)
    series = ours_series(ablation, groups, paper, views)
    t = Table(ablation, abl.title, preset, views, series, groups, results_dir=Path(results_dir))
    if ablation == "weight_sharing":
        t.series.append(difference_series(series[0], series[1], paper, abl.paper_table))
        header = ["setting", "parameters (ours, this preset)", "parameters (ours at paper-m)", "parameters (paper)"]
        rows = []
        for value, g in groups.items():
            _, setting = ABLATIONS[ablation].paper_series(value)
            pp = paper_values(paper, abl.paper_table, "LegoFormer-M", setting, "params", "")
            run_p, _, _ = g.extra("param_counts", "run", "total")
            m_p, _, _ = g.extra("param_counts", "paper_m", "total")
            paper_p = pp.get(None)
            rows.append([ABLATIONS[ablation].label(value), _count(run_p, g.status), _count(m_p, g.status),
                         _count(paper_p, "–")])
            for metric, v, pv in (("params_run", run_p, None), ("params_paper_m", m_p, paper_p)):
                t.csv_extra.append(_extra_row(ablation, value, metric, ours_mean=v, paper=pv,
                                              status="ok" if v is not None else g.status))
        t.extras.append(("Parameter counts (a shared layer counted once)", header, rows))
        depths = sorted({(r["config"].get("n_enc_layers"), r["config"].get("n_dec_layers"))
                         for g in groups.values() for r in g.runs if r.get("config")})
        if depths:  # what the runs were trained with (committed runs may predate SHARING_DEPTH)
            shown = " and ".join(f"{e} encoder + {d} decoder layers" for e, d in depths)
            t.notes.append(f"The arms' depth in these runs: {shown}; the shared arm defines one layer on each side "
                           "and applies it that many times. The paper shares all 8 + 8 layers of -M (168M -> 30.6M "
                           "parameters); `lego.experiments.ablations.SHARING_DEPTH` "
                           f"({SHARING_DEPTH['n_enc_layers']} + {SHARING_DEPTH['n_dec_layers']}) is what this checkout "
                           "trains, because at the shared setup's 2 + 1 layers sharing would leave the decoder alone.")
    if ablation == "decoding_schemes":
        header = ["scheme", "forward time, ms (median)", "peak memory, MB", "batch x views", "device"]
        rows = []
        for value, g in groups.items():
            tm, ts, _ = g.extra("inference", "time_ms_median")
            mm, ms, _ = g.extra("inference", "peak_memory_mb")
            inf = (g.runs[0].get("extra", {}).get("inference") if g.runs else None) or {}
            shape = f"{inf['batch']} x {inf['views']}" if inf else ""
            rows.append([ABLATIONS[ablation].label(value), _pm(tm, ts, 1, g.status), _pm(mm, ms, 1, g.status), shape,
                         inf.get("device", "")])
            for metric, v, s in (("time_ms", tm, ts), ("peak_memory_mb", mm, ms)):
                t.csv_extra.append(_extra_row(ablation, value, metric, ours_mean=v, ours_std=s,
                                              status="ok" if v is not None else g.status))
        method = next((g.runs[0].get("extra", {}).get("inference", {}).get("memory_method")
                       for g in groups.values() if g.runs), None)
        t.extras.append(("Inference cost of one forward pass on a fixed batch (random images; the paper reports "
                         "none)", header, rows))
        if method:
            t.notes.append(f"Memory: {method}.")
    if ablation == "main_results":
        cats = sorted({c for g in groups.values() for m in g.runs for c in (m.get("per_category", {}).get("1") or {})},
                      key=lambda c: (CATEGORY_ORDER.index(c) if c in CATEGORY_ORDER else 99, c))
        header = ["category"] + [f"{ABLATIONS[ablation].label(v)} {label}" for v in groups for _, label in METRICS] \
            + [f"{BASELINE_LABELS[b]} {label}" for b in BASELINE_LABELS for _, label in METRICS]
        rows = []
        for cat in cats + ["overall"]:
            row = [cat]
            for value, g in groups.items():
                model, _ = ABLATIONS[ablation].paper_series(value)
                for metric, _ in METRICS:
                    mean, std, n = g.stat(metric, 1, None if cat == "overall" else cat)
                    pv = paper_values(paper, "comparison_single_view", model, "", metric, cat).get(1)
                    missing = "missing" if g.status == "ok" else g.status
                    cell = Cell(mean, std, n, missing if mean is None else "ok", pv)
                    row.append(cell.text())
                    t.csv_extra.append(_extra_row(ablation, value, metric, views=1, category=cat, ours_mean=mean,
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
    t.series += baseline_series(groups, views)
    seeds = sorted({len(g.runs) for g in groups.values() if g.runs})
    any_run = next((m for g in groups.values() for m in g.runs), None)
    if any_run:
        t.notes.insert(0, f"Preset `{any_run.get('params', {}).get('PRESET')}`, data "
                          f"`{any_run.get('params', {}).get('DATA_DIR')}`, {any_run.get('n_test_objects')} test objects, "
                          f"seeds per setting: {', '.join(map(str, seeds))}, IoU at τ = {any_run.get('threshold')}.")
    else:
        t.notes.insert(0, "No finished runs yet: every cell of ours is missing.")
    if stale:
        t.notes.append(f"Left out: {len(stale)} finished run(s) whose model is not the one this checkout trains "
                       f"(other training code, data or preset; `python -m lego sweep` retrains them): "
                       + ", ".join(f"`{m.get('run_id')}`" for m in stale) + ".")
    return t


# ------------------------------------------------------------------------------------ all tables
def collect(results_dir: str | os.PathLike = "results", *, preset: str | None = None,
            only: Iterable[str] | None = None, paper_dir: str | os.PathLike | None = None,
            figures: bool = True) -> dict[str, dict[str, Path]]:
    """Write results/<ablation>.{csv,md,tex} and results/figures/<ablation>.png for each ablation in
    `only` (default: all), and results/tables.md with every ablation that has run folders (whatever
    `only` says, so a partial sweep never drops the other tables). `preset` picks the runs when folders
    of several presets exist. Returns {ablation: {"csv", "md", "tex", "png"...: path}}."""
    from lego.base.paths import project_path

    results = project_path(results_dir)
    names = parse_names(only)
    if preset is None:
        found = presets_found(results) - {None}
        if len(found) > 1:
            raise UsageError(f"{results}: runs of several presets ({', '.join(sorted(found))}); expected --preset NAME "
                             "to choose one")
        preset = next(iter(found), None)
    paper_dir = Path(paper_dir) if paper_dir else PAPER_DIR
    paper = load_paper(paper_dir)
    if not paper:
        raise UsageError(f"{paper_dir}: no paper tables (*.csv); expected the transcribed tables of lego/experiments/paper_tables/")
    written: dict[str, dict[str, Path]] = {}
    in_tables = [n for n in ABLATIONS if n in names or (results / n).is_dir()]
    mds = []
    tables = {name: build_table(name, results, paper, preset) for name in in_tables}
    family = discussion.family_of(tables.values())  # every comparison, adjusted as one family of claims
    for name, t in tables.items():
        md = to_markdown(t, family)
        mds.append(md)
        if name not in names:
            continue
        out = {"csv": atomic.write_text(results / f"{name}.csv", to_csv(t)),
               "md": atomic.write_text(results / f"{name}.md", md),
               "tex": atomic.write_text(results / f"{name}.tex", to_tex(t))}
        if figures:
            out["png"] = save_png(table_figure(t), results / "figures" / f"{name}.png")
            if name == "main_results":
                out["png_categories"] = save_png(categories_figure(t), results / "figures" / "main_results_categories.png")
            views = max(ABLATIONS[name].compare_views)
            if profiles := discussion.profiles(t, views):  # the share of objects above each IoU, per setting
                out["png_profile"] = save_png(profile_figure(profiles, title=f"{t.title}: IoU at {views} views"),
                                              results / "figures" / f"{name}_profile.png")
        written[name] = out
    atomic.write_text(results / "tables.md", "# Tables: ours beside the paper's\n\n"
                      f"Generated by `python -m lego collect` from the run folders under `{results_dir}/`.\n\n"
                      + "\n".join(mds))
    return written
