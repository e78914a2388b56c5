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
run and the schemes-lego run need the same model, and the main-results -M run is the train-views 8
model. weight_sharing's two arms are deeper than `BASE` (`SHARING_DEPTH`, 4 + 4 layers) and share
their configuration otherwise. `ablation_config` is the one place that maps notebook
parameters to a config.

Which runs exist, their ids, configs and model keys is `lego.experiments.plan`'s job; this module only describes
the tables.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

from lego.base.config import ABLATION_BASE, SCHEMES
from lego.base.errors import UsageError
from lego.base.views import DEFAULT_VIEWS

BASE = ABLATION_BASE  # the paper's shared ablation setup (a config fact: lego.base.config.ABLATION_BASE)
MAIN_M_TRAIN_VIEWS = 8  # LegoFormer-M of the main table is trained on 8 views (§4.1)
EVAL_VIEWS = ",".join(map(str, DEFAULT_VIEWS))  # the paper's evaluation view counts, as a notebook parameter
NOTEBOOK_DIR = Path("notebooks") / "ablations"
# The weight-sharing arms' depth. The paper shares all 8 encoder and all 8 decoder layers of -M (Supp. "Reducing model
# dimensionality": 168M -> 30.6M parameters); at the shared setup's 2 + 1 layers sharing would merge two encoder layers
# and leave the decoder alone, so both arms have 4 + 4 layers, and the shared arm defines one layer on each side,
# applied 4 times. The other ablations keep the shared setup's depth.
SHARING_DEPTH = {"n_enc_layers": 4, "n_dec_layers": 4}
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
             overrides=lambda v: {**BASE, **SHARING_DEPTH, "share_layers": bool(v)},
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
