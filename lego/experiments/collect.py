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

import hashlib
import os
from pathlib import Path
from typing import Any, Iterable

from lego.base import atomic
from lego.base.atomic import read_json
from lego.base.errors import UsageError
from lego.base.views import DEFAULT_VIEWS
from lego.compute.fingerprint import file_sha256, short_hash
from lego.data.taxonomy import STAMP_FILE, TAXONOMY_FILE
from lego.experiments import confirmation_report, discussion, draws, extras, plan
from lego.experiments.ablations import ABLATIONS, parse_names
from lego.experiments.experiment_file import SWEEP_FOLDER
from lego.experiments.figures import profile_figure, save_png, table_figure
from lego.experiments.outputs import CONFIRMATION_DONE, CONFIRMATION_FOLDER, move_aside
from lego.experiments.paper import (  # noqa: F401
    BASELINE_LABELS,
    BASELINE_RULE,
    CATEGORY_ORDER,
    METRICS,
    PAPER_DIR,
    load_paper,  # (re-exported: notebooks and tests read them here)
    paper_values,
)
from lego.experiments.table_formats import to_csv, to_markdown, to_tex
from lego.experiments.table_model import Cell, Group, Series, Table, baseline_series, difference_series, mean_std  # noqa: F401 (re-exported)

TOO_FEW_TEST_OBJECTS = 30  # below this many test objects a table says its intervals mean nothing (tiny: 1 a category)
RUN_FOLDER = "_folder"  # the key under which a scanned metrics.json keeps the folder it was read from

# ------------------------------------------------------------------------------------ our runs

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
            m[RUN_FOLDER] = str(run_dir)  # where its per-object metrics are (its folder, whatever its name)
            key = plan.current_model_key(m) if check_models else None
            if key is not None and not plan.same_model((m.get("model") or {}).get("key"), key):
                stale.append(m)
            else:
                finished.append(m)
            continue
        st = read_json(run_dir / "status.json")
        if st is not None and st.get("status") == "failed":
            failed.append(st)
    return finished, failed, stale


def has_runs(results_dir: Path, ablation: str) -> bool:
    """Whether results_dir/<ablation>/ holds a run folder with a metrics.json."""
    return any((results_dir / ablation).glob("*/metrics.json"))


DATASET_MARKS = (TAXONOMY_FILE, STAMP_FILE, "ShapeNetRendering", "ShapeNetVox32", "pix3d.json")  # a dataset's root
SWEEP_MARKS = ("tables.md", "RUN_RECORD.json", SWEEP_FOLDER)  # what a sweep, or an earlier collect, leaves in its folder


def check_results_folder(results: Path) -> None:
    """UsageError (one line) unless `results` is a results folder, the only kind the collector writes its 15 tables
    and figures into: one that holds run folders (<ablation>/<run>/metrics.json), or one a sweep or an earlier collect
    wrote (its tables.md, RUN_RECORD.json or .sweep/). A dataset's folder is refused by name (`collect --results DATA`
    wrote the tables into the dataset)."""
    if marks := [m for m in DATASET_MARKS if (results / m).exists()]:
        raise UsageError(f"--results {results}: is a dataset (it holds {marks[0]}), not a sweep's results folder; "
                         "expected the folder of a sweep's run folders (<ablation>/<run>/metrics.json), e.g. results")
    if not any(results.glob("*/*/metrics.json")) and not any((results / m).exists() for m in SWEEP_MARKS):
        raise UsageError(f"--results {results}: holds no run folders (<ablation>/<run>/metrics.json) and no tables of "
                         "an earlier collect; expected the results folder of a sweep (e.g. results, or the --results "
                         "of `python -m lego sweep`)")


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

def ours_series(ablation: str, groups: dict[Any, Group], paper: list[dict], views: list[int]) -> list[Series]:
    abl = ABLATIONS[ablation]
    out = []
    for value, g in groups.items():
        model, setting = ABLATIONS[ablation].paper_series(value)
        single_view = plan.ablation_config(ablation, "tiny", value).variant == "s"  # evaluated at one view only
        cells: dict[str, dict[int, Cell]] = {}
        for metric, _ in METRICS:
            pv = paper_values(paper, abl.paper_table, model, setting, metric)
            row = {}
            for k in views:
                mean, std, n = g.stat(metric, k)
                if mean is None and single_view and k != 1:
                    row[k] = Cell(None, None, 0, "derived", pv.get(k))  # e.g. -S, a single-view model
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



# ------------------------------------------------------------------------------------ one table

def table_views(groups: dict[Any, Group], paper: list[dict], table: str) -> list[int]:
    """The paper's view counts for the table plus any other count we evaluated."""
    ours = {int(k) for g in groups.values() for m in g.runs for k in m.get("views", [])}
    theirs = {r["views"] for r in paper if r["table"] == table and r["views"] is not None}
    return sorted(ours | theirs) or list(DEFAULT_VIEWS)


def build_table(ablation: str, results_dir: Path, paper: list[dict], preset: str | None) -> Table:
    abl = ABLATIONS[ablation]
    finished, failed, stale = scan_runs(results_dir, ablation)
    groups = group_runs(ablation, finished, failed, preset)
    views = table_views(groups, paper, abl.paper_table)
    series = ours_series(ablation, groups, paper, views)
    t = Table(ablation, abl.title, preset, views, series, groups, results_dir=Path(results_dir))
    extras.build(t, paper)
    t.series += baseline_series(groups, views)
    seeds = sorted({len(g.runs) for g in groups.values() if g.runs})
    any_run = next((m for g in groups.values() for m in g.runs), None)
    if any_run:
        t.notes.insert(0, f"Preset `{any_run.get('params', {}).get('PRESET')}`, data "
                          f"`{any_run.get('params', {}).get('DATA_DIR')}`, {any_run.get('n_test_objects')} test objects, "
                          f"seeds per setting: {', '.join(map(str, seeds))}, IoU at τ = {any_run.get('threshold')}.")
        n = any_run.get("n_test_objects")
        if isinstance(n, int) and n < TOO_FEW_TEST_OBJECTS:
            t.notes.insert(1, f"Only {n} test objects: the intervals below are those of these few objects (zero width "
                              "where every seed agrees) and mean nothing beyond them; this is a check that the sweep "
                              "runs, not a finding.")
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
    check_results_folder(results)  # before anything is written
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
    keeper = HandEdits(results)
    in_tables = [n for n in ABLATIONS if n in names or has_runs(results, n)]
    mds = []
    tables = {name: build_table(name, results, paper, preset) for name in in_tables}
    family = discussion.family_of(tables.values())  # every comparison, adjusted as one family of claims
    for name, t in tables.items():
        md = to_markdown(t, family)
        mds.append(md)
        if name not in names:
            continue
        out = {"csv": keeper.write_text(results / f"{name}.csv", to_csv(t)),
               "md": keeper.write_text(results / f"{name}.md", md),
               "tex": keeper.write_text(results / f"{name}.tex", to_tex(t))}
        if figures:
            out["png"] = save_png(table_figure(t), results / "figures" / f"{name}.png")
            for stem, fig in extras.figures(t).items():
                out[f"png_{stem}"] = save_png(fig, results / "figures" / f"{stem}.png")
            if profile := save_profile(t, results / "figures" / f"{name}_profile.png"):
                out["png_profile"] = profile
        written[name] = out
    keeper.write_text(results / "tables.md", "# Tables: ours beside the paper's\n\n"
                      f"Generated by `python -m lego collect` from the run folders under `{results_dir}/`.\n\n"
                      + "\n".join(mds))
    scored = [t for t in tables.values() if confirmation_runs(t)]
    if scored:
        folders = draws.draw_folders(results, preset)
        other_draws = {draw: {n: build_table(n, folder, paper, preset) for n in ABLATIONS if has_runs(folder, n)}
                       for draw, folder in folders.items() if folder != results}
        write_confirmation(results, scored, f"`python -m lego collect` from "
                           f"`{results_dir}/<ablation>/<run>/{CONFIRMATION_FOLDER}/`", development=family,
                           figures=figures, other_draws=other_draws, draw_folders=folders, keeper=keeper)
    keeper.save()
    return written


class HandEdits:
    """What `collect` wrote into a results folder, file by file (<results>/.sweep/written.json: name -> SHA-256), so
    that a table a user edited by hand since is moved aside with a line (into .replaced/), never overwritten
    silently. A file never recorded (a fresh clone's committed tables) is the collector's."""

    def __init__(self, results: Path):
        self.results = results
        self.path = results / SWEEP_FOLDER / "written.json"
        self.digests: dict[str, str] = atomic.read_json(self.path) or {}

    def write_text(self, path: Path, text: str) -> Path:
        name = path.relative_to(self.results).as_posix()
        recorded = self.digests.get(name)
        if recorded is not None and path.is_file() and file_sha256(path) != recorded \
                and path.read_text(errors="replace") != text:
            where = move_aside(path)
            print(f"lego collect: {path} was edited by hand since it was written: kept as {where}")
        atomic.write_text(path, text)
        self.digests[name] = hashlib.sha256(text.encode()).hexdigest()
        return path

    def save(self) -> None:
        atomic.write_json(self.path, self.digests)


def save_profile(table: Table, path: Path, evaluation: str | None = None, *, where: str = "") -> Path | None:
    """The table's performance profiles (the share of objects above each IoU, per setting) at its largest comparison
    view count, on `evaluation`'s per-object files (`discussion.profiles`), drawn into `path`; None when no setting
    has per-object files. `where` names that test set in the title."""
    views = max(ABLATIONS[table.ablation].compare_views)
    profiles = discussion.profiles(table, views, evaluation=evaluation)
    if not profiles:
        return None
    title = f"{table.title}\nIoU at {views} views, {where}" if where else f"{table.title}: IoU at {views} views"
    return save_png(profile_figure(profiles, title=title), path)


def confirmation_runs(table: Table) -> list[Path]:
    """The run folders of `table` whose model was scored on the confirmation test set."""
    return [Path(r[RUN_FOLDER]) for g in table.groups.values() for r in g.runs
            if (Path(r[RUN_FOLDER]) / CONFIRMATION_FOLDER / CONFIRMATION_DONE).is_file()]


def write_confirmation(results: Path, tables: list[Table], made_by: str,
                       development: discussion.Family | None = None, figures: bool = True,
                       other_draws: dict[int, dict[str, Table]] | None = None,
                       draw_folders: dict[int, Path] | None = None, keeper: "HandEdits | None" = None) -> Path:
    """results/confirmation.md: every table's verdicts on the confirmation test set, adjusted as one family, after
    the two test sets side by side (`lego.experiments.confirmation_report`; `development`: the family of
    results/tables.md, by default that of `tables`), the verdicts pooled over the draws of the training data where
    `other_draws` holds the tables of other draws' sweeps ({dataset seed: {ablation: Table}}, `lego.experiments.draws`),
    and each table's performance profiles on the confirmation set (figures/<ablation>_profile_confirmation.png)."""
    family = discussion.family_of(tables, evaluation=CONFIRMATION_FOLDER)
    development = development or discussion.family_of(tables)
    head = (confirmation_report.verdict_lines(confirmation_report.paired(development, family))
            + confirmation_report.mean_lines(tables, CONFIRMATION_FOLDER))
    if other_draws:
        by_draw = {draws.DEVELOPMENT_SEED: {t.ablation: t for t in tables}, **other_draws}
        folders = draw_folders or {draws.DEVELOPMENT_SEED: results}
        head += draws.markdown_lines(draws.pooled_comparisons(by_draw, CONFIRMATION_FOLDER), folders, results)
    head += ["## The verdicts, table by table", ""]
    parts = []
    for t in tables:
        parts.append(discussion.markdown(t, family, evaluation=CONFIRMATION_FOLDER))
        stem = f"{t.ablation}_profile_{CONFIRMATION_FOLDER}"
        if figures and save_profile(t, results / "figures" / f"{stem}.png", CONFIRMATION_FOLDER, where="confirmation set"):
            parts.append(f"![{t.title}: performance profiles on the confirmation set](figures/{stem}.png)\n")
    text = "\n".join(parts)
    return (keeper.write_text if keeper else atomic.write_text)(
        results / "confirmation.md", "# The verdicts on the confirmation test set\n\n"
                             f"Generated by {made_by}.\n\n" + "\n".join(head) + "\n" + text)
