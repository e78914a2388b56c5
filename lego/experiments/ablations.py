"""The ablations, one `Ablation` record per entry of the experiment file (config/config.yaml, `ablations:`).

Each entry says which notebook reports one run, which notebook parameter (and config field) the grid varies and
its values (or arms with their own overrides), the paper table it sits beside, and which generic extras it
measures (`lego.experiments.extras`). The notebooks, the plan, the collector and the figures all read these
records; nothing here runs anything, and nothing outside the experiment file names an ablation.

    query_count       N_QUERIES    2, 3, 4, 6, 8, 12, 16               (Supp. Table "query count")
    train_views       TRAIN_VIEWS  2, 4, 8, 0 (= drawn from [1, 10))   (Supp. Table "training view count")
    weight_sharing    SHARE_LAYERS False, True (4 + 4 layers)          (Supp. Table "weight sharing")
    decoding_schemes  SCHEME       naive, naive_nar, naive_full, lego  (Table "decoding schemes")
    main_results      VARIANT      m (trained on 8 views), s (1 view)  (Table 1 and the per-category table)

Every arm trains the paper's shared ablation configuration `BASE` (LegoFormer-M, 12 queries, trained with 4 views)
with the entry's overrides and its own value, so the query-count 12 run, the train-views 4 run and the schemes-lego
run need the same model, and the main-results -M run is the train-views 8 model. Which runs exist, their ids,
configs and model keys is `lego.experiments.plan`'s job.
"""

from __future__ import annotations

import os
from collections.abc import MutableMapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

from lego.base.config import ABLATION_BASE
from lego.base.errors import UsageError
from lego.base.views import DEFAULT_VIEWS
from lego.experiments import experiment_file

BASE = ABLATION_BASE  # the paper's shared ablation setup (a config fact: lego.base.config.ABLATION_BASE)
EVAL_VIEWS = ",".join(map(str, DEFAULT_VIEWS))  # the paper's evaluation view counts, as a notebook parameter


def _format(template: str, value: Any) -> str:
    return template.format(value=value)


@dataclass(frozen=True)
class Arm:
    """One grid value of an ablation: its notebook-parameter value, run-folder slug, series label, overrides."""

    value: Any
    setting: str
    label: str
    overrides: dict[str, Any]
    paper_model: str
    paper_setting: str


@dataclass(frozen=True)
class Ablation:
    """One table of the paper and the notebook that reproduces it, one arm per run (an experiment-file entry)."""

    name: str
    title: str
    notebook: Path  # the notebook papermill executes as a report of one run
    param: str  # the notebook parameter the grid varies
    arms: tuple[Arm, ...]
    paper_table: str  # lego/experiments/paper_tables/<paper_table>.csv
    enabled: bool = True  # False: run only when asked for by name (`only`)
    reference: Any = None  # the value the others are compared with in the discussion (the paper's choice)
    compare_views: tuple[int, ...] = (1, 4)  # view counts at which the discussion compares settings
    views_as_rows: bool = False  # the paper's layout: evaluation views as rows (else as columns)
    row_header: str = "arm"  # the first column's name when the series are rows (default: the entry's field)
    figure: str = "views"  # "views": metrics against evaluation views; "grid": against the value at a few views
    extras: tuple[str, ...] = field(default_factory=tuple)  # lego.experiments.extras by name
    seeds: int | None = None  # its own seed count (seeds 0..seeds-1 of every arm), else the sweep's
    eval_views: str | None = None  # its own evaluation view counts ("1,4"), else the sweep's

    def seed_count(self, sweep_seeds: int) -> int:
        """How many seeds each arm runs: the entry's own count when it has one, else the sweep's."""
        return int(self.seeds) if self.seeds is not None else int(sweep_seeds)

    @property
    def values(self) -> tuple:
        return tuple(a.value for a in self.arms)

    def arm(self, value: Any) -> Arm:
        exact = [a for a in self.arms if type(a.value) is type(value) and a.value == value]
        by_text = [a for a in self.arms if str(a.value) == str(value)]  # e.g. "8" from a command line
        if exact or by_text:
            return (exact or by_text)[0]
        raise UsageError(f"{self.name}: {self.param}={value!r} is not one of its values "
                         f"({', '.join(map(repr, self.values))})")

    def overrides(self, value: Any) -> dict[str, Any]:
        """The config overrides of `value`'s run: the shared setup, the entry's overrides, the arm's."""
        return dict(self.arm(value).overrides)

    def setting(self, value: Any) -> str:
        return self.arm(value).setting

    def label(self, value: Any) -> str:
        return self.arm(value).label

    def paper_series(self, value: Any) -> tuple[str, str]:
        a = self.arm(value)
        return a.paper_model, a.paper_setting


def from_entry(name: str, entry: dict[str, Any]) -> Ablation:
    """The record of one validated experiment-file entry (defaults filled in by the schema)."""
    paper = {"table": "", "model": "LegoFormer-M", "setting": "", **entry.get("paper", {})}
    arms_in = experiment_file.entry_arms(entry)
    arms = []
    for a in arms_in:
        v = a["value"]
        overrides = {**BASE, **entry.get("overrides", {})}
        if entry.get("field"):
            overrides[entry["field"]] = v
        overrides.update(a.get("overrides", {}))
        arms.append(Arm(value=v, setting=a.get("setting") or _format(entry["setting"], v),
                        label=a.get("label") or _format(entry["label"], v), overrides=overrides,
                        paper_model=a.get("paper_model") or paper["model"],
                        paper_setting=a.get("paper_setting", _format(paper["setting"], v))))
    slugs = [a.setting for a in arms]
    if len(set(slugs)) != len(slugs):
        raise UsageError(f"ablations.{name}: two arms share a run-folder slug ({', '.join(slugs)}); expected one each")
    return Ablation(name=name, title=entry["title"], notebook=Path(entry["notebook"]), param=entry["param"],
                    arms=tuple(arms), paper_table=paper["table"], enabled=entry["enabled"],
                    reference=entry.get("reference"), compare_views=tuple(entry["compare_views"]),
                    views_as_rows=entry["layout"] == "views_as_rows", row_header=entry.get("row_header") or entry.get("field")
                    or (" × ".join(entry["grid"]) if "grid" in entry else "arm"),
                    figure=entry["figure"], extras=tuple(entry["extras"]), seeds=entry.get("seeds"),
                    eval_views=entry.get("eval_views"))


def from_config(config: dict[str, Any]) -> dict[str, Ablation]:
    return {name: from_entry(name, entry) for name, entry in config["ablations"].items()}


class _FromExperimentFile(MutableMapping):
    """A mapping read from the experiment file (config/config.yaml, or $LEGO_EXPERIMENT) on first use, not at import:
    a bad experiment file breaks only the commands that read it (`python -m lego train --help` imports this module).
    `use` replaces what it holds without reading the file."""

    def __init__(self, part):
        self._part, self._data = part, None

    def _loaded(self) -> dict:
        if self._data is None:
            self._data = self._part(experiment_file.load())
        return self._data

    def __getitem__(self, key):
        return self._loaded()[key]

    def __setitem__(self, key, value):
        self._loaded()[key] = value

    def __delitem__(self, key):
        del self._loaded()[key]

    def __iter__(self):
        return iter(self._loaded())

    def __len__(self) -> int:
        return len(self._loaded())

    def __repr__(self) -> str:
        return repr(self._loaded())

    def replace(self, data: dict) -> None:
        self._data = dict(data)


ABLATIONS: MutableMapping[str, Ablation] = _FromExperimentFile(from_config)
SWEEP_SET: MutableMapping[str, Any] = _FromExperimentFile(lambda c: dict(c.get(experiment_file.SET_KEY) or {}))
# (SWEEP_SET: the sweep-wide `set:`)


def use(config: dict[str, Any]) -> None:
    """Make `config`'s ablations (and its sweep-wide `set:`) the ones every reader sees (a job started with
    `--experiment FILE`)."""
    ABLATIONS.replace(from_config(config))
    SWEEP_SET.replace(config.get(experiment_file.SET_KEY) or {})


def get_ablation(name: str) -> Ablation:
    if name not in ABLATIONS:
        raise UsageError(f"unknown ablation {name!r}: expected one of {', '.join(ABLATIONS)}")
    return ABLATIONS[name]


def parse_names(names: Sequence[str] | None) -> list[str]:
    """Ablation names (default: every enabled one), each checked, each once (`--only a,a` ran and recorded every
    run of `a` twice)."""
    names = list(dict.fromkeys(names)) if names else [n for n, a in ABLATIONS.items() if a.enabled]
    for n in names:
        get_ablation(n)
    return names


def notebook_path(abl: Ablation) -> Path:
    """Its notebook, or the one of that name in $LEGO_ABLATION_NOTEBOOKS (tests point it at stand-ins)."""
    folder = os.environ.get("LEGO_ABLATION_NOTEBOOKS")
    return Path(folder) / abl.notebook.name if folder else abl.notebook
