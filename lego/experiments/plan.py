"""The plan of the main job: which runs, models and stems exist, their ids, configs, keys and paths.

This module is the one owner of run identity. The workflow (workflow/Snakefile), the jobs it runs
(`lego.experiments.tasks`), the ablation notebooks, the collector and `python -m lego sweep --dry-run` all ask it;
nothing re-derives a run id, a config or a model key.

    run     one ablation notebook for one grid value and seed -> results/<ablation>/<run-id>/metrics.json
    model   one unique training (several runs share it)        -> runs/models/<model-key>/cache.json
    stem    one pretrained CNN stem per dataset and stem config -> runs/stems/<stem-key>/stem.json

A run id is a readable slug of the grid value and the seed (`run_id`: results/query_count/q12-seed0); its metrics.json
carries a hash of every notebook parameter that changes the result (`run_identity`). A model key is a readable
prefix and a hash of the config's model identity, the dataset's fingerprint and the training code's version
(`lego.compute.fingerprint.model_key`). `lego.experiments.outputs` says whether an output present on disk is a
complete one of this plan; the workflow remakes one that is not.
"""

from __future__ import annotations

import contextlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Sequence

from lego.base.atomic import read_json
from lego.base.config import LegoConfig
from lego.base.errors import DataError, UsageError
from lego.base.paths import project_path
from lego.base.presets import PRESETS, get_preset, resolve
from lego.base.views import parse_views
from lego.compute.fingerprint import data_fingerprint, model_key, same_model, short_hash, stem_key
from lego.compute.versions import STEM_THREADS, TRAIN_THREADS  # noqa: F401 (the jobs' threads; re-exported)
from lego.data.synth import CONFIRMATION_SEED
from lego.data.taxonomy import N_RENDERINGS, TAXONOMY_FILE
from lego.experiments.ablations import ABLATIONS, EVAL_VIEWS, SWEEP_SET, get_ablation, notebook_path, parse_names
from lego.experiments.ablations import use as use_ablations
from lego.experiments.experiment_file import SWEEP_FOLDER
from lego.experiments.job_resources import (  # noqa: F401 (re-exported)
    FIRST,
    S_STEP_SECONDS,
    SEED_PRIORITY,
    SMALL_LAYERS,
    STEP_COST_PER_EXTRA_LAYER,
    STEP_SECONDS,
    expected_training_seconds,
    training_priority,
    training_resources,
)
from lego.experiments.synthetic_data import confirmation_size, synthetic_seed, synthetic_size  # noqa: F401

TINY_VIEWS = 4  # LEGO_TINY=1: evaluate at most this many views
TINY_MAX_STEPS = 5  # LEGO_TINY=1: train at most this many steps
HASH_EXCLUDED = frozenset({"RUN_DIR", "MODEL_CACHE", "ABLATION"})  # where a run is written (and the name the generic
# notebook is told, notebooks/ablations/ablation.ipynb) do not change its result


# ------------------------------------------------------------------------------------ configs
def variant_preset(preset: str, variant: str) -> str:
    """The preset for `variant`: for "s", paper-m -> paper-s, small -> small-s, tiny -> tiny-s when it exists."""
    if variant != "s":
        return preset
    sibling = {"paper-m": "paper-s"}.get(preset, f"{preset}-s")
    return sibling if sibling in PRESETS else preset


def ablation_config(ablation: str, preset: str, value: Any, *, seed: int = 0, max_steps: int = -1) -> LegoConfig:
    """The LegoConfig of one run: `preset` (its -S sibling for VARIANT="s"), the ablation's overrides,
    the seed, and max_steps when positive (smoke tests)."""
    arm = get_ablation(ablation).overrides(value)
    name = variant_preset(preset, arm["variant"])
    overrides = {**paper_defaults(name), **SWEEP_SET, **arm, "seed": int(seed)}
    if max_steps is not None and int(max_steps) > 0:
        overrides["max_steps"] = int(max_steps)
    return resolve(name, overrides)


def paper_defaults(preset: str) -> dict[str, Any]:
    """What a sweep sets on a paper preset: its VGG16 is the ImageNet one, frozen, as in the paper (§3.1; the preset itself
    leaves it random, so that tests and `info` fetch nothing). `set: {pretrained_backbone: false}` undoes it."""
    return {"pretrained_backbone": True} if get_preset(preset).backbone == "vgg16" else {}


def params_config(ablation: str, params: dict[str, Any]) -> LegoConfig:
    """The LegoConfig a run with these notebook parameters trains."""
    return ablation_config(ablation, params["PRESET"], params[get_ablation(ablation).param], seed=params["SEED"],
                           max_steps=params.get("MAX_STEPS", -1))


def eval_views_for(cfg: LegoConfig, text: str | Sequence[int]) -> list[int]:
    """-S is evaluated on one view (the paper's single-view setting); -M at every requested count."""
    views = parse_views(text, name="EVAL_VIEWS")
    return [1] if cfg.variant == "s" else views


def run_identity(ablation: str, **params: Any) -> dict[str, Any]:
    """{"ablation", "params", "params_hash", "run_id", "setting"} of one run of `ablation`.

    `params` are the notebook's parameters (UPPER_CASE); RUN_DIR and MODEL_CACHE do not enter the
    hash. DATA_DIR enters it as given (normalised), so another dataset gives other run ids.
    """
    abl = get_ablation(ablation)
    if abl.param not in params:
        raise UsageError(f"{ablation}: parameter {abl.param} is missing (expected one of {list(abl.values)})")
    key = {k: v for k, v in params.items() if k not in HASH_EXCLUDED}
    if "DATA_DIR" in key:
        key["DATA_DIR"] = os.path.normpath(str(key["DATA_DIR"]))
    digest = short_hash({"ablation": ablation, **key}, 8)
    value = params[abl.param]
    return {"ablation": ablation, "params": key, "params_hash": digest,
            "run_id": run_id(ablation, value, params.get("SEED", 0)), "setting": {abl.param: value}}


def run_id(ablation: str, value: Any, seed: int) -> str:
    """A run's folder name under results/<ablation>/: its arm's slug and its seed (e.g. q12-seed0). What else
    the run depends on (preset, dataset, view counts, steps) names the results folder or is checked from its
    metrics.json (`params_hash`)."""
    return f"{get_ablation(ablation).setting(value)}-seed{int(seed)}"


def current_model_key(metrics: dict[str, Any]) -> str | None:
    """The model key this checkout would train for a finished run's metrics.json (its parameters, its
    dataset's fingerprint, today's training code), or None where that cannot be worked out here (the
    dataset is not on this machine, or the parameters name no preset this checkout knows)."""

    p = metrics.get("params") or {}
    try:
        return model_key(params_config(metrics["ablation"], p), project_path(p["DATA_DIR"]))
    except (KeyError, TypeError, ValueError, UsageError, DataError, OSError):
        return None


def tiny_settings(data_dir: str, eval_views: str, max_steps: int) -> tuple[str, str, str, int]:
    """LEGO_TINY=1 (tests, CI): -> (PRESET, DATA_DIR, EVAL_VIEWS, MAX_STEPS) shrunk to the tiny configuration.

    A tiny synthetic dataset is kept if DATA_DIR is one; otherwise data/synthetic-tiny is used (and made
    if missing). View counts above TINY_VIEWS are dropped and training stops after TINY_MAX_STEPS.
    """
    from lego.data.taxonomy import STAMP_FILE
    from lego.jobs.model_cache import default_data_dir, ensure_data

    stamp = project_path(data_dir) / STAMP_FILE
    small_enough = False
    if stamp.is_file():
        with contextlib.suppress(ValueError, OSError):
            small_enough = json.loads(stamp.read_text()).get("objects_per_category", 99) <= 3
    if not small_enough:
        data_dir = default_data_dir("tiny")
        ensure_data(data_dir)
    views = [v for v in parse_views(eval_views, name="EVAL_VIEWS") if v <= TINY_VIEWS] or [1]
    steps = TINY_MAX_STEPS if max_steps is None or int(max_steps) <= 0 else min(int(max_steps), TINY_MAX_STEPS)
    return "tiny", str(data_dir), ",".join(map(str, views)), steps


# ------------------------------------------------------------------------------------ job resources
# (lego.experiments.job_resources; re-exported: the rules and tests read them here)
def baselines_per_object_path(results: str | os.PathLike, data_dir: str | os.PathLike) -> Path:
    """results/baselines/<dataset folder name>.csv.gz: the baselines' per-object scores on that dataset's test split."""
    return project_path(results) / "baselines" / f"{Path(str(data_dir)).name}.csv.gz"


# ------------------------------------------------------------------------------------ the plan
SETTING_NAMES = ("preset", "data", "confirmation", "results", "models", "stems", "seeds", "only", "eval_views", "max_steps",
                 "tutorials")
PATH_SETTINGS = ("data", "confirmation", "results", "models", "stems", "tutorials")  # the settings that are paths
CONFIRMATION_AUTO = "auto"  # the confirmation setting's default: <data>-confirm for a synthetic dataset, else none


def default_results(preset: str, data: str) -> str:
    """results/ for the committed `small` tables (preset small on data/synthetic-small); any other preset or dataset
    gets results/<preset>-<dataset folder>, so its runs never mix with (or overwrite) the committed ones."""
    name = Path(os.path.normpath(str(data))).name
    return "results" if (preset, name) == ("small", "synthetic-small") else f"results/{preset}-{name}"


@dataclass(frozen=True)
class Settings:
    """What a sweep was asked for: the sweep keys of the experiment file (config/config.yaml, validated against
    workflow/schemas/config.schema.yaml, which declares each of them once) and its ablations."""

    preset: str
    data: str
    results: str = "results"
    models: str = "runs/models"
    stems: str = "runs/stems"
    seeds: int = 1
    only: tuple[str, ...] = ()
    eval_views: str = EVAL_VIEWS
    max_steps: int = -1
    tutorials: str = ""  # folder of the tutorials' executed copies ("" = none)
    confirmation: str = CONFIRMATION_AUTO  # the confirmation test set ("" = none; `confirmation_data`)
    experiment: dict[str, Any] = field(default_factory=dict, compare=False, hash=False, repr=False)

    def __post_init__(self):
        for name in PATH_SETTINGS:  # paths: the strings given
            value = str(getattr(self, name))
            if value.startswith("-"):  # a relative path every program would read as an option: made absolute
                value = str(project_path(value))
            object.__setattr__(self, name, value)
        if not self.results:
            object.__setattr__(self, "results", default_results(self.preset, self.data))
        object.__setattr__(self, "only", tuple(self.only))
        if self.preset not in PRESETS:
            raise UsageError(f"preset {self.preset}: expected one of {', '.join(PRESETS)}")
        if int(self.seeds) < 1:
            raise UsageError(f"seeds {self.seeds}: expected at least 1")
        parse_names(self.only or None)
        views = parse_views(self.eval_views, name="eval_views")
        if views[-1] > N_RENDERINGS:  # else every run would fail after its training
            raise UsageError(f"eval_views {self.eval_views}: {views[-1]} views is more than the {N_RENDERINGS} "
                             "renderings per object of the 3D-R2N2 layout")
        if synthetic_size(self.data) and synthetic_seed(self.data) == CONFIRMATION_SEED:
            raise UsageError(f"data {self.data}: dataset seed {CONFIRMATION_SEED} draws the confirmation test set "
                             "(lego.data.synth.CONFIRMATION_SEED); expected another draw, e.g. "
                             f"synthetic-{synthetic_size(self.data)}-draw2")
        if int(self.max_steps) == 0 or int(self.max_steps) < -1:
            raise UsageError(f"max_steps {self.max_steps}: expected a positive count, or -1 for the preset's own")

    @classmethod
    def from_config(cls, config: dict[str, Any]) -> "Settings":
        """The settings of a validated experiment config (`lego.experiments.experiment_file.load`); its ablations
        become the ones every reader sees."""
        use_ablations(config)
        only = config.get("only") or ()
        if isinstance(only, str):  # `snakemake --config only=a,b`
            only = [s.strip() for s in only.split(",") if s.strip()]
        return cls(**{k: config[k] for k in SETTING_NAMES if k != "only"}, only=tuple(only), experiment=config)

    def to_config(self) -> dict[str, Any]:
        """The experiment config of these settings (what the workflow's jobs read back)."""
        return {**self.experiment, **{k: getattr(self, k) for k in SETTING_NAMES}, "only": list(self.only)}

    @property
    def confirmation_data(self) -> str | None:
        """The confirmation test set every run's model is also scored on (evaluation only), or None: the setting's
        path, or with "auto" `<data>-confirm` beside a synthetic dataset (`data synth --confirmation` makes it)."""
        if self.confirmation == CONFIRMATION_AUTO:  # the same set for every draw of the training data
            size = synthetic_size(self.data)
            return os.path.join(os.path.dirname(os.path.normpath(self.data)), f"synthetic-{size}-confirm") if size else None
        return self.confirmation or None

    @property
    def sweep_dir(self) -> Path:
        """<results>/.sweep: what belongs to the sweeps of this results folder and to no other (the experiment file its
        jobs read, a log and a benchmark per job). Inside the results folder, so two results folders never share one,
        whichever models folder they train into."""
        return Path(self.results) / SWEEP_FOLDER

    @property
    def logs_dir(self) -> Path:
        """<results>/.sweep/logs: one log per job of the workflow."""
        return self.sweep_dir / "logs"

    @property
    def benchmarks_dir(self) -> Path:
        """<results>/.sweep/benchmarks: Snakemake's wall time and memory of each job (the run record reads them)."""
        return self.sweep_dir / "benchmarks"


@dataclass
class Run:
    ablation: str
    value: Any
    seed: int
    params: dict[str, Any]  # the notebook parameters, RUN_DIR and MODEL_CACHE included
    run_id: str
    params_hash: str
    run_dir: Path
    config: LegoConfig
    model_key: str

    @property
    def name(self) -> str:
        return f"{self.ablation}/{self.run_id}"

    @property
    def metrics_path(self) -> Path:
        return self.run_dir / "metrics.json"

    @property
    def notebook(self) -> Path:
        """The ablation's notebook (its experiment-file entry), or its stand-in in $LEGO_ABLATION_NOTEBOOKS (tests)."""
        return project_path(notebook_path(ABLATIONS[self.ablation]))

    def status(self) -> str:
        """"done" (metrics.json of these parameters and of this run's model), "failed" (status.json says
        so) or "pending". A finished run whose preset, data or training code changed since is pending."""
        metrics = read_json(self.metrics_path)
        if (metrics is not None and metrics.get("params_hash") == self.params_hash
                and same_model((metrics.get("model") or {}).get("key"), self.model_key)):
            return "done"
        status = read_json(self.run_dir / "status.json")
        if status is not None and status.get("status") == "failed" and status.get("params_hash") == self.params_hash:
            return "failed"
        return "pending"


@dataclass
class Model:
    key: str
    config: LegoConfig
    preset: str  # the preset it was resolved from (small, small-s, ...)
    folder: Path
    eval_views: list[int]
    stem_key: str | None  # the pretrained stem it trains on, if any
    runs: list[str] = field(default_factory=list)  # the runs that share it

    @property
    def done_path(self) -> Path:
        return self.folder / "cache.json"

    @property
    def resources(self) -> dict[str, Any]:
        return training_resources(self.config)


@dataclass
class Plan:
    """Every run of the requested ablations x seeds in a fixed order (ablation, value, seed), the unique
    models they train and the stems those need."""

    settings: Settings
    runs: list[Run]
    models: dict[str, Model]
    stems: dict[str, LegoConfig]  # stem key -> a config that makes it

    @classmethod
    def build(cls, settings: Settings) -> "Plan":
        s = settings
        data_root = project_path(s.data)
        data_fingerprint(data_root) if data_root.exists() else None  # a one-line DataError for a non-dataset
        results = project_path(s.results)
        runs: list[Run] = []
        models: dict[str, Model] = {}
        stems: dict[str, LegoConfig] = {}
        for name in parse_names(s.only or None):
            abl = ABLATIONS[name]
            views = abl.eval_views or s.eval_views  # its own view counts, else the sweep's
            for value in abl.values:
                for seed in range(abl.seed_count(s.seeds)):
                    params = {"PRESET": s.preset, "DATA_DIR": s.data, "SEED": seed, "EVAL_VIEWS": views,
                              "MAX_STEPS": int(s.max_steps), abl.param: value}
                    info = run_identity(name, **params)
                    run_dir = results / name / info["run_id"]
                    params.update(RUN_DIR=str(run_dir), MODEL_CACHE=str(project_path(s.models)), ABLATION=name)
                    cfg = ablation_config(name, s.preset, value, seed=seed, max_steps=s.max_steps)
                    key = _model_key(cfg, s.data)
                    runs.append(Run(name, value, seed, params, info["run_id"], info["params_hash"], run_dir, cfg, key))
                    if key not in models:
                        skey = stem_key(cfg, data_root) if cfg.stem == "pretrained" else None
                        if skey is not None:
                            stems.setdefault(skey, cfg)
                        models[key] = Model(key, cfg, variant_preset(s.preset, cfg.variant),
                                            project_path(s.models) / key, eval_views_for(cfg, views), skey)
                    else:  # shared with a run of other view counts: evaluated at both
                        union = set(models[key].eval_views) | set(eval_views_for(cfg, views))
                        models[key].eval_views = sorted(union)
                    models[key].runs.append(runs[-1].name)
        return cls(settings, runs, models, stems)

    def run(self, name: str) -> Run:
        """The run "<ablation>/<run-id>"."""
        for r in self.runs:
            if r.name == name:
                return r
        raise UsageError(f"run {name}: not in this plan (expected one of `python -m lego sweep --dry-run`'s runs)")

    def model(self, key: str) -> Model:
        if key not in self.models:
            raise UsageError(f"model {key}: not in this plan (the preset, data or training code changed since it "
                             "was planned?)")
        return self.models[key]

    @property
    def data_marker(self) -> Path:
        """The file whose presence says the dataset is there: the synth stamp of a synthetic dataset, else
        the split file."""
        from lego.data.taxonomy import STAMP_FILE, TAXONOMY_FILE

        root = project_path(self.settings.data)
        return root / (STAMP_FILE if self.synthetic_size else TAXONOMY_FILE)

    @property
    def synthetic_size(self) -> str | None:
        return synthetic_size(self.settings.data)

    def stem_path(self, key: str) -> Path:
        return project_path(self.settings.stems) / key / "stem.json"

    def baselines_path(self, tau: float | None = None) -> Path:
        from lego.jobs.model_cache import baselines_path

        tau = self.runs[0].config.threshold if tau is None else tau
        return baselines_path(self.settings.data, tau, self.settings.models)

    def baselines_per_object_path(self) -> Path:
        return baselines_per_object_path(self.settings.results, self.settings.data)

    def tables_path(self) -> Path:
        return project_path(self.settings.results) / "tables.md"

    def tutorial_names(self) -> list[str]:
        return [p.stem for p in tutorial_notebooks()]


def check_confirmation(settings: "Settings") -> None:
    """A one-line DataError when the confirmation set is a user's dataset that is not there."""
    data = settings.confirmation_data
    if data and not confirmation_size(data) and not (project_path(data) / TAXONOMY_FILE).is_file():
        raise DataError(f"confirmation {data}: no dataset there ({TAXONOMY_FILE} is missing); expected a test set "
                        "in the 3D-R2N2 layout, or confirmation \"\" for none")


def _model_key(cfg: LegoConfig, data: str) -> str:
    """model_key, or a placeholder while the dataset does not exist yet (a dry run before `data synth`)."""
    root = project_path(data)
    if not root.exists():
        return f"{cfg.variant}-{cfg.scheme}-q{cfg.n_queries}-seed{cfg.seed}-nodata"
    return model_key(cfg, root)


# ------------------------------------------------------------------------------------ the tutorials
TUTORIAL_DIR = Path("notebooks")


def tutorial_notebooks(only: Iterable[str] | None = None) -> list[Path]:
    """notebooks/0*.ipynb (the tutorials, in order), or those whose name starts with one of `only` ("01", ...)."""
    from lego.base.paths import project_root

    found = sorted((project_root() / TUTORIAL_DIR).glob("[0-9][0-9]_*.ipynb"))
    if only:
        want = list(only)
        found = [p for p in found if any(p.name.startswith(w) for w in want)]
        if not found:
            raise UsageError(f"--only {','.join(want)}: no tutorial matches (expected prefixes such as 01,04)")
    return found
