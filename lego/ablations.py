"""The paper's ablations, one `Ablation` record each: the grid, its notebook parameter, the config each
grid value trains, the paper's table, the figure and the labels. The notebooks, the sweep and the
collector all read these records; nothing here runs anything.

    query_count       N_QUERIES    2, 3, 4, 6, 8, 12, 16               (Supp. Table "query count")
    train_views       TRAIN_VIEWS  2, 4, 8, 0 (= drawn from [1, 10))   (Supp. Table "training view count")
    weight_sharing    SHARE_LAYERS False, True                         (Supp. Table "weight sharing")
    decoding_schemes  SCHEME       naive, naive_nar, naive_full, lego  (Table "decoding schemes")
    main_results      VARIANT      m (trained on 8 views), s (1 view)  (Table 1 and the per-category table)

All but main_results vary one field of the paper's shared ablation configuration `BASE`
(LegoFormer-M, 12 queries, trained with 4 views), so the query-count 12 run, the train-views 4
run, the sharing-vanilla run and the schemes-lego run need the same model, and the main-results
-M run is the train-views 8 model. `ablation_config` is the one place that maps notebook
parameters to a config.

A run id is a readable slug of the grid value and the seed plus a hash of every parameter that
changes the result (`describe_run`), so a finished run is recognised and not recomputed.
"""

from __future__ import annotations

import contextlib
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

from lego.config import SCHEMES
from lego.errors import UsageError
from lego.views import DEFAULT_VIEWS, parse_views
from lego.fingerprint import short_hash
from lego.paths import project_path

BASE = {"variant": "m", "scheme": "lego", "n_queries": 12, "train_views": 4, "share_layers": False}
MAIN_M_TRAIN_VIEWS = 8  # LegoFormer-M of the main table is trained on 8 views (§4.1)
EVAL_VIEWS = ",".join(map(str, DEFAULT_VIEWS))  # the paper's evaluation view counts, as a notebook parameter
TINY_VIEWS = 4  # LEGO_TINY=1: evaluate at most this many views
TINY_MAX_STEPS = 5  # LEGO_TINY=1: train at most this many steps
NOTEBOOK_DIR = Path("notebooks") / "ablations"
SCHEME_LABELS = {"naive": "Naive", "naive_nar": "Naive-nAR", "naive_full": "Naive-Full", "lego": "LegoFormer-M"}


def _main_overrides(value: Any) -> dict[str, Any]:
    if value == "m":
        return {**BASE, "train_views": MAIN_M_TRAIN_VIEWS}
    if value == "s":  # the -S preset's own training setup (1 view), with the paper's 12 queries
        return {"variant": "s", "scheme": "lego", "n_queries": 12, "share_layers": False, "train_views": 1,
                "val_views": 1}
    raise UsageError(f"VARIANT={value!r}: expected m or s")


@dataclass(frozen=True)
class Ablation:
    """One table of the paper and the notebook that reproduces it, one grid value per run."""

    name: str
    param: str  # the notebook parameter the grid varies
    values: tuple  # the grid
    title: str
    paper_table: str  # paper/<paper_table>.csv
    overrides: Callable[[Any], dict[str, Any]]  # grid value -> config overrides (the shared BASE, one field changed)
    setting: Callable[[Any], str]  # grid value -> short slug for run ids: q12, tv1-10, shared, naive_nar, m
    label: Callable[[Any], str]  # grid value -> readable series name in tables and figures
    paper_series: Callable[[Any], tuple[str, str]]  # grid value -> (model, setting) of its series in the paper table
    reference: Any = None  # the grid value the others are compared with in the discussion (the paper's choice)
    compare_views: tuple[int, ...] = (1, 4)  # view counts at which the discussion compares settings
    views_as_rows: bool = False  # the paper's layout: evaluation views as rows (else as columns)
    figure: str = "views"  # "views": metrics against evaluation views; "grid": against the grid value at a few views

    @property
    def notebook(self) -> Path:
        return NOTEBOOK_DIR / f"{self.name}.ipynb"


ABLATIONS: dict[str, Ablation] = {a.name: a for a in (
    Ablation("query_count", "N_QUERIES", (2, 3, 4, 6, 8, 12, 16), "Number of queries (decomposition factors)",
             "view_count_vs_query_count", overrides=lambda v: {**BASE, "n_queries": int(v)},
             setting=lambda v: f"q{v}", label=lambda v: f"{v} queries",
             paper_series=lambda v: ("LegoFormer-M", f"n_queries={v}"), reference=12, views_as_rows=True,
             figure="grid"),
    Ablation("train_views", "TRAIN_VIEWS", (2, 4, 8, 0), "Training view count", "training_view_counts",
             overrides=lambda v: {**BASE, "train_views": int(v)},
             setting=lambda v: "tv1-10" if v == 0 else f"tv{v}",
             label=lambda v: "trained on [1, 10)" if v == 0 else f"trained on {v}",
             paper_series=lambda v: ("LegoFormer-M", f"train_views={v}"), reference=4, compare_views=(1, 4, 20)),
    Ablation("weight_sharing", "SHARE_LAYERS", (False, True), "ALBERT-style weight sharing", "weight_sharing",
             overrides=lambda v: {**BASE, "share_layers": bool(v)},
             setting=lambda v: "shared" if v else "vanilla", label=lambda v: "parameter sharing" if v else "vanilla",
             paper_series=lambda v: ("LegoFormer-M", f"share_layers={'true' if v else 'false'}"), reference=False,
             views_as_rows=True),
    Ablation("decoding_schemes", "SCHEME", (*(s for s in SCHEMES if s != "lego"), "lego"), "Decoding schemes",
             "comparison_decoding_schemes", overrides=lambda v: {**BASE, "scheme": str(v)},
             setting=str, label=lambda v: SCHEME_LABELS[v],
             paper_series=lambda v: ("LegoFormer-M", f"scheme={v}"), reference="lego", views_as_rows=True),
    Ablation("main_results", "VARIANT", ("m", "s"), "Main results: LegoFormer-M and -S", "multi_view_comparison",
             overrides=_main_overrides, setting=str, label=lambda v: f"LegoFormer-{str(v).upper()}",
             paper_series=lambda v: (f"LegoFormer-{str(v).upper()}", ""), reference="m", compare_views=(1,)),
)}
assert set(SCHEME_LABELS) == set(SCHEMES)


def get_ablation(name: str) -> Ablation:
    if name not in ABLATIONS:
        raise UsageError(f"unknown ablation {name!r}: expected one of {', '.join(ABLATIONS)}")
    return ABLATIONS[name]


def parse_names(names: Sequence[str] | None) -> list[str]:
    """Ablation names (default: all), each checked."""
    names = list(names) if names else list(ABLATIONS)
    for n in names:
        get_ablation(n)
    return names


# ------------------------------------------------------------------------------------ configs
def variant_preset(preset: str, variant: str) -> str:
    """The preset for `variant`: for "s", paper-m -> paper-s, small -> small-s, tiny -> tiny-s when it exists."""
    from lego.config import PRESETS

    if variant != "s":
        return preset
    sibling = {"paper-m": "paper-s"}.get(preset, f"{preset}-s")
    return sibling if sibling in PRESETS else preset


def ablation_config(ablation: str, preset: str, value: Any, *, seed: int = 0, max_steps: int = -1):
    """The LegoConfig of one run: `preset` (its -S sibling for VARIANT="s"), the ablation's overrides,
    the seed, and max_steps when positive (smoke tests)."""
    from lego.config import resolve

    overrides = dict(get_ablation(ablation).overrides(value))
    name = variant_preset(preset, overrides["variant"])
    overrides["seed"] = int(seed)
    if max_steps is not None and int(max_steps) > 0:
        overrides["max_steps"] = int(max_steps)
    return resolve(name, overrides)


def params_config(ablation: str, params: dict[str, Any]):
    """The LegoConfig a run with these notebook parameters trains (`ablation_config` of PRESET, the
    ablation's value, SEED and MAX_STEPS)."""
    return ablation_config(ablation, params["PRESET"], params[get_ablation(ablation).param], seed=params["SEED"],
                           max_steps=params.get("MAX_STEPS", -1))


def eval_views_for(cfg, text: str | Sequence[int]) -> list[int]:
    """-S is evaluated on one view (the paper's single-view setting); -M at every requested count."""
    views = parse_views(text, name="EVAL_VIEWS")
    return [1] if cfg.variant == "s" else views


# ------------------------------------------------------------------------------------ run ids
HASH_EXCLUDED = frozenset({"RUN_DIR", "MODEL_CACHE"})  # where a run is written does not change its result


def describe_run(ablation: str, **params: Any) -> dict[str, Any]:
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
    run_id = f"{abl.setting(value)}-seed{params.get('SEED', 0)}-{digest}"
    return {"ablation": ablation, "params": key, "params_hash": digest, "run_id": run_id,
            "setting": {abl.param: value}}


def tiny_settings(data_dir: str, eval_views: str, max_steps: int) -> tuple[str, str, str, int]:
    """LEGO_TINY=1 (tests, CI): -> (PRESET, DATA_DIR, EVAL_VIEWS, MAX_STEPS) shrunk to the tiny configuration.

    A tiny synthetic dataset is kept if DATA_DIR is one; otherwise data/synthetic-tiny is used (and made
    if missing). View counts above TINY_VIEWS are dropped and training stops after TINY_MAX_STEPS.
    """
    from lego.data.synth import STAMP_FILE
    from lego.model_cache import default_data_dir, ensure_data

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
