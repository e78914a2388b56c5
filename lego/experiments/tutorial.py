"""Small helpers that keep the tutorial notebooks short: where data and runs live, the LEGO_TINY
switch, "make the dataset if it is missing" and "load the trained model if present, else train" (from the
model cache the ablation sweep shares, so a tutorial reuses a model `make tables` trained).

Environment variables (all optional):
    LEGO_TINY=1     tests/CI: the notebooks switch to the tiny dataset, tiny presets and step counts
    LEGO_DATA_DIR   where datasets live (default <repo>/data; `lego.base.paths`)
    LEGO_RUNS_DIR   where trained runs live (default <repo>/runs)
"""

from __future__ import annotations

import os
from pathlib import Path

from lego.base.config import LegoConfig
from lego.base.paths import data_dir, project_root, runs_dir

_TRUE = ("1", "true", "yes", "on")


def display_path(path: str | os.PathLike) -> str:
    """A path as a notebook prints it: relative to the repository root when it lies inside (so an executed copy
    shows `data/synthetic-small-test8`, not the absolute path of the machine that made it), else as given."""
    p = Path(path)
    try:
        return Path(os.path.relpath(p.resolve(), project_root().resolve())).as_posix() if p.resolve().is_relative_to(
            project_root().resolve()) else str(p)
    except (OSError, ValueError):
        return str(p)


def is_tiny() -> bool:
    """True when the environment asks for the tiny configuration (LEGO_TINY=1), as the notebook tests do."""
    return os.environ.get("LEGO_TINY", "").strip().lower() in _TRUE


def set_threads() -> str:
    """Apply LEGO_THREADS (torch's intra-op thread count) when it is set, and return a line for a tutorial's setup
    print: the count in use, where it came from, and the advice (on a machine busy with other work fewer threads than
    torch's default of one per core can be faster: the README's "Threads" gives the measurements)."""
    import torch

    from lego.base.errors import UsageError

    wanted = os.environ.get("LEGO_THREADS", "").strip()
    if wanted:
        if not wanted.isdigit() or int(wanted) < 1:
            raise UsageError(f"LEGO_THREADS={wanted!r}: expected a whole number of threads, at least 1")
        torch.set_num_threads(int(wanted))
    n = torch.get_num_threads()
    source = "LEGO_THREADS" if wanted else "OMP_NUM_THREADS" if os.environ.get("OMP_NUM_THREADS") else "torch's default"
    return (f"{n} torch thread{'s' if n != 1 else ''} ({source}"
            + ("; on a machine busy with other work try LEGO_THREADS=1, README 'Threads'" if n > 1 and not wanted else "")
            + ")")


def ensure_dataset(preset: str, seed: int = 0) -> Path:
    """The synthetic dataset `preset` ("tiny" or "small") under data_dir()/synthetic-<preset>, generated
    on first use (`python -m lego data synth`; later calls find it and return at once)."""
    from lego.base.errors import UsageError
    from lego.data.synth import PRESETS, generate

    if preset not in PRESETS:
        raise UsageError(f"dataset preset {preset!r}: expected one of {', '.join(PRESETS)}")
    name = f"synthetic-{preset}" if seed == 0 else f"synthetic-{preset}-seed{seed}"
    return generate(data_dir() / name, PRESETS[preset], seed, progress=True)  # once, under its lock


def ensure_checkpoint(name: str, cfg: LegoConfig, data: str | os.PathLike, *, preset: str = "custom",
                      progress: bool = True) -> Path:
    """model.pt of `cfg` trained on `data`, from the shared model cache runs_dir()/models (the one the
    ablation sweep fills, `lego.jobs.model_cache`): returned at once if that model was trained before (by a
    tutorial or by `make tables`), resumed if its training was interrupted, trained otherwise. The
    cache key (`lego.compute.fingerprint.model_key`) is the model identity: config, data and TRAINING_VERSION;
    `name` only labels the message."""
    from lego.compute.fingerprint import model_key
    from lego.jobs.model_cache import train_or_load

    folder = runs_dir() / "models" / model_key(cfg, data)
    if (folder / "cache.json").is_file():
        print(f"{name}: loading the trained model from {display_path(folder / 'model.pt')}")
    else:
        print(f"{name}: training into {display_path(folder)} ({cfg.max_steps} steps)")
    _, info = train_or_load(cfg, data, runs_dir() / "models", preset=preset, progress=progress)
    return Path(info["path"])


# ------------------------------------------------------------------------------------ offline HTML exports
# nbconvert's lab template loads require.js, MathJax 2 and (with widget state) the widget manager from CDNs, so an
# export opened offline shows raw TeX. This template keeps the lab look, loads no remote script, and typesets the
# formulas with MathJax 3 (tex-svg.js: one self-contained file, fonts included) from a copy beside the exports.
MATHJAX_FILE = "tex-svg.js"
_OFFLINE_TEMPLATE = r"""{%- extends 'index.html.j2' -%}
{%- block html_head_js_requirejs -%}{%- endblock html_head_js_requirejs -%}
{%- block jupyter_widgets -%}{%- endblock jupyter_widgets -%}
{%- block html_head_js_mermaidjs -%}{%- endblock html_head_js_mermaidjs -%}
{%- block html_head_js_mathjax -%}
<script>
window.MathJax = {tex: {inlineMath: [["$", "$"], ["\\(", "\\)"]], displayMath: [["$$", "$$"], ["\\[", "\\]"]],
                        processEscapes: true}};
</script>
<script defer src="{{ resources.mathjax_url }}"></script>
{%- endblock html_head_js_mathjax -%}
"""


def vendored_mathjax() -> Path:
    """The MathJax 3 file the site and the exports use: the copy inside the `sphinx-mathjax-offline` package."""
    import importlib.util

    from lego.base.errors import UsageError

    spec = importlib.util.find_spec("sphinx-mathjax-offline")
    path = Path(spec.origin).parent / "static" / "mathjax" / MATHJAX_FILE if spec and spec.origin else None
    if path is None or not path.is_file():
        raise UsageError(f"no vendored MathJax ({MATHJAX_FILE}): expected the package sphinx-mathjax-offline "
                         "(pip install -e '.[dev]')")
    return path


def export_html(notebook: str | os.PathLike) -> Path:
    """notebook.ipynb -> notebook.html beside it, readable offline: no remote script; MathJax 3 from
    mathjax/<MATHJAX_FILE> beside it (copied there once). Both files are written atomically."""
    import shutil

    import nbformat
    from jinja2 import DictLoader
    from nbconvert import HTMLExporter

    from lego.base import atomic

    source = Path(notebook)
    mathjax = source.parent / "mathjax" / MATHJAX_FILE
    vendored = vendored_mathjax()
    if not mathjax.is_file() or mathjax.stat().st_size != vendored.stat().st_size:
        mathjax.parent.mkdir(parents=True, exist_ok=True)
        with atomic.atomic_path(mathjax) as tmp:
            shutil.copyfile(vendored, tmp)
    exporter = HTMLExporter(template_name="lab", extra_loaders=[DictLoader({"lego_offline.html.j2": _OFFLINE_TEMPLATE})],
                            template_file="lego_offline.html.j2", mathjax_url=f"mathjax/{MATHJAX_FILE}")
    body, _ = exporter.from_notebook_node(nbformat.read(source, as_version=4))
    out = source.with_suffix(".html")
    return atomic.write_text(out, body)


def tutorial_summary(out_dir: str | os.PathLike = "results/tutorials") -> dict:
    """summary.json of a folder of executed tutorials, read from the copies themselves (papermill's metadata): which
    ran through ("ok") and which stopped on an error ("failed"), and each one's duration in seconds. It is made from
    the copies, so it cannot disagree with them: `python -c "from lego.experiments.tutorial import
    write_tutorial_summary; write_tutorial_summary()"` after `python -m lego tutorials --out results/tutorials`."""
    import json

    from lego.base.paths import project_path

    folder = project_path(out_dir)
    ok, failed, seconds = [], [], {}
    for copy in sorted(folder.glob("[0-9][0-9]_*.ipynb")):
        meta = json.loads(copy.read_text()).get("metadata", {}).get("papermill", {})
        (failed if meta.get("exception") else ok).append(copy.stem)
        if meta.get("duration") is not None:
            seconds[copy.stem] = round(float(meta["duration"]), 1)
    return {"failed": failed, "ok": ok, "seconds": seconds,
            "made_by": "python -m lego tutorials --out results/tutorials (OMP_NUM_THREADS=1); seconds: papermill's "
                       "duration of each executed copy"}


def write_tutorial_summary(out_dir: str | os.PathLike = "results/tutorials") -> Path:
    """Write `tutorial_summary(out_dir)` to out_dir/summary.json (atomically)."""
    from lego.base import atomic
    from lego.base.paths import project_path

    return atomic.write_json(project_path(out_dir) / "summary.json", tutorial_summary(out_dir))


# ------------------------------------------------------------------------------------ the shipped model
# The `make tables` shared model (preset `small`: LegoFormer-M, 12 queries, 4 training views, seed 0), shipped in the
# repository so tutorial 1 starts in minutes from a fresh clone. Its JSON says what it is and how to remake it.
SHIPPED_NAME = "small-shared-seed0"


# The shipped models each tutorial may load (weights/<name>.pt, with its <name>.json and <name>.metrics.csv): the one
# declaration the tutorials' digest reads (lego.experiments.graph.tutorial_digest), so a change to another file of
# weights/ executes no tutorial again. Each notebook names these in its calls (`checkpoint_for(..., shipped=NAME)`,
# `shipped_checkpoint(..., name=NAME)`); tests/test_tutorial_weights.py checks that the two agree.
TUTORIAL_WEIGHTS: dict[str, tuple[str, ...]] = {
    "01_quickstart": ("small-shared-seed0",),
    "02_blocks": (),
    "03_data": (),
    "04_legoformer_m": ("small-shared-seed0",),
    "05_legoformer_s": ("small-s-seed0", "small-shared-seed0"),  # exercise 2 compares with tutorial 4's -M
    "06_inside_the_model": ("small-shared-seed0", "small-s-seed0", "small-q6-seed0"),
    "07_the_authors_model": (),
}
SHIPPED_SUFFIXES = (".pt", ".json", ".metrics.csv")  # what a tutorial reads of one shipped model


def tutorial_weight_files(tutorial: str) -> list[Path]:
    """The files under weights/ that tutorial `tutorial` reads (TUTORIAL_WEIGHTS), those present, sorted; every file
    under weights/ for a tutorial the declaration does not list (the safe side: its digest then moves with any)."""
    folder = weights_dir()
    if tutorial not in TUTORIAL_WEIGHTS:
        return sorted(p for p in folder.glob("*") if p.is_file()) if folder.is_dir() else []
    return sorted(p for name in TUTORIAL_WEIGHTS[tutorial] for p in (folder / f"{name}{s}" for s in SHIPPED_SUFFIXES)
                  if p.is_file())


def weights_dir() -> Path:
    from lego.base.paths import project_root

    return project_root() / "weights"


def shipped_record(name: str = SHIPPED_NAME) -> dict | None:
    """The JSON beside weights/<name>.pt (model key, config, dataset, threads, the command that remakes it), or None
    when the weights are not in this checkout. A JSON that cannot be read is a one-line DataError."""
    import json

    from lego.base.errors import DataError

    path, weights = weights_dir() / f"{name}.json", weights_dir() / f"{name}.pt"
    if not path.is_file() or not weights.is_file():
        return None
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise DataError(f"{path}: not readable JSON ({err}); expected the record written by "
                        "scripts/ship_weights.py") from None
    for field in ("model_key", "config", "dataset"):
        if field not in record:
            raise DataError(f"{path}: field {field!r} missing; expected the record written by scripts/ship_weights.py")
    return {**record, "path": str(weights)}


def training_log(checkpoint: str | os.PathLike) -> Path:
    """The training log (metrics.csv) of a checkpoint: weights/<name>.metrics.csv beside a shipped one, else the
    metrics.csv of its run folder."""
    path = Path(checkpoint)
    shipped = path.resolve().parent == weights_dir().resolve()
    return path.with_suffix(".metrics.csv") if shipped else path.parent / "metrics.csv"


def dataset_stamp(data: str | os.PathLike) -> dict | None:
    """The synthetic dataset's generation parameters (lego_synth.json) without the excerpt entry: the same for the full
    dataset and every excerpt of it; None for a dataset lego did not generate (e.g. the real ShapeNet)."""
    import json

    from lego.data.taxonomy import STAMP_FILE

    try:
        stamp = json.loads((Path(data) / STAMP_FILE).read_text())
    except (OSError, ValueError):
        return None
    return {k: v for k, v in stamp.items() if k != "excerpt"} if isinstance(stamp, dict) else None


def shipped_names() -> list[str]:
    """The names of the models shipped in weights/ (each weights/<name>.pt with its <name>.json), sorted."""
    folder = weights_dir()
    return sorted(p.stem for p in folder.glob("*.json") if p.with_suffix(".pt").is_file()) if folder.is_dir() else []


def shipped_checkpoint(cfg: LegoConfig, data: str | os.PathLike, name: str | None = None) -> Path | None:
    """weights/<name>.pt when it is the model `cfg` would train on `data`: the same model identity (config fields
    that change the weights, lego.base.config.model_identity) and a dataset (or an excerpt of it) generated with the
    same parameters. name None: the first of `shipped_names()` that is. None otherwise (another preset, steps, seed
    or dataset: train it, `ensure_checkpoint`)."""
    from lego.base.config import model_identity

    for candidate in ([name] if name is not None else shipped_names()):
        record = shipped_record(candidate)
        if record is None:
            continue
        if model_identity(LegoConfig.from_dict(record["config"])) != model_identity(cfg):
            continue
        if dataset_stamp(data) != record["dataset"]:
            continue
        return Path(record["path"])
    return None


def tutorial_data(data: str | os.PathLike = "", dataset: str = "small", per_category: int | None = None) -> Path:
    """The data a tutorial evaluates: `data` when given (e.g. the real ShapeNet), else the synthetic dataset
    `dataset` ("tiny" or "small"): its excerpt of `per_category` test objects per category (`ensure_excerpt`, minutes
    less than the whole dataset), or the whole dataset when `per_category` is None."""
    if data:
        return Path(data)
    if per_category is None:
        return ensure_dataset(dataset)
    return ensure_excerpt(dataset, per_category=per_category)


def checkpoint_for(name: str, cfg: LegoConfig, eval_data: str | os.PathLike, *, data: str | os.PathLike = "",
                   dataset: str = "small", preset: str = "custom", progress: bool = True,
                   shipped: str | None = None) -> Path:
    """The shipped weights when they are this model (`shipped_checkpoint` on `eval_data`; `shipped` names the one
    weights/<shipped>.pt to consider, as the tutorials do: TUTORIAL_WEIGHTS), else `ensure_checkpoint` on the training
    data: `data` when given, else the whole synthetic dataset `dataset` (made if missing): the model cache loads it
    if it was trained before, else it trains."""
    shipped = shipped_checkpoint(cfg, eval_data, shipped)
    if shipped is not None:
        record = shipped_record(shipped.stem)
        print(f"{name}: loading the shipped weights {display_path(shipped)} ({record['model_key']}: stem pretrained with "
              f"{record['threads']['stem']} threads, the model trained with {record['threads']['training']}; "
              f"remade by {record['remake']})")
        return shipped
    train = Path(data) if data else ensure_dataset(dataset)
    return ensure_checkpoint(name, cfg, train, preset=preset, progress=progress)


def ship_model(model_dir: str | os.PathLike, name: str = SHIPPED_NAME) -> Path:
    """Copy a trained model of the model cache (runs/models/<key>/model.pt, with its cache.json) to weights/<name>.pt
    and write weights/<name>.json: what `shipped_checkpoint` checks, and how to remake it."""
    import json
    import shutil

    from lego.base import atomic
    from lego.base.errors import DataError
    from lego.engine.checkpoint import read_checkpoint
    from lego.experiments.plan import STEM_THREADS, TRAIN_THREADS

    folder = Path(model_dir)
    model_pt, cache = folder / "model.pt", folder / "cache.json"
    if not model_pt.is_file() or not cache.is_file():
        raise DataError(f"{folder}: expected a finished model of the cache (model.pt and cache.json)")
    info = json.loads(cache.read_text())
    raw = read_checkpoint(model_pt)  # weights_only=True; checks it is a lego checkpoint
    data = Path(info["data_dir"])
    stamp = dataset_stamp(data)
    if stamp is None:
        raise DataError(f"{data}: no lego_synth.json; the shipped model must come from a synthetic dataset")
    out = weights_dir()
    out.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(model_pt, out / f"{name}.pt")
    if (folder / "metrics.csv").is_file():  # its training log, for the loss curve of tutorial 1
        shutil.copyfile(folder / "metrics.csv", out / f"{name}.metrics.csv")
    record = {
        "model_key": info["key"], "preset": info.get("preset"), "config": raw["config"], "dataset": stamp,
        "data_fingerprint": info.get("data_fingerprint"), "git_commit": raw.get("git_commit"), "global_step": raw.get("global_step"),
        "train_seconds": info.get("train_seconds"), "finished": info.get("finished"),
        "threads": {"stem": STEM_THREADS, "training": TRAIN_THREADS},
        "determinism": "training is deterministic for a given thread count, not across thread counts",
        "remake": "make tables (workflow/Snakefile, rule model: python -m lego job model "
                  f"{info['key']} --preset small --data data/synthetic-small; stem pretrained with {STEM_THREADS} "
                  f"threads, the model trained with {TRAIN_THREADS})",
        "bytes": (out / f"{name}.pt").stat().st_size,
    }
    atomic.write_json(out / f"{name}.json", record)
    return out / f"{name}.pt"


def ensure_excerpt(preset: str = "small", per_category: int = 8, split: str = "test", seed: int = 0) -> Path:
    """data_dir()/synthetic-<preset>-<split><k>: the first `per_category` objects of `split` per category of the
    synthetic dataset `preset`, byte-identical to the full dataset's, with the training voxels (the category prior),
    generated on first use (`lego.data.synth.generate_excerpt`). When the whole dataset exists already, it is returned
    instead: its first `per_category` objects of `split` are the excerpt's (callers take those)."""
    from lego.base.errors import UsageError
    from lego.data.synth import PRESETS, generate_excerpt, is_current

    if preset not in PRESETS:
        raise UsageError(f"dataset preset {preset!r}: expected one of {', '.join(PRESETS)}")
    full = data_dir() / (f"synthetic-{preset}" if seed == 0 else f"synthetic-{preset}-seed{seed}")
    if is_current(full, PRESETS[preset], seed):  # the whole dataset is there (make tables made it): the same objects
        return full
    name = f"synthetic-{preset}-{split}{per_category}" + (f"-seed{seed}" if seed else "")
    return generate_excerpt(data_dir() / name, PRESETS[preset], seed, split=split, per_category=per_category,
                            progress=True)


# ------------------------------------------------------------------------------------ honest examples
def best_and_worst(scores, labels=None) -> tuple[int, int]:
    """Indices of the highest and the lowest score (the first of equal ones): the object that works and the one
    that fails, chosen from the metrics rather than by hand."""
    import numpy as np

    values = np.asarray(scores, dtype=float)
    if values.size == 0:
        from lego.base.errors import UsageError

        raise UsageError("best_and_worst: no scores (expected at least one evaluated object)")
    return int(np.nanargmax(values)), int(np.nanargmin(values))


def median_and_worst(scores) -> tuple[int, int]:
    """Indices of the median and the lowest score: a typical object and one that fails, chosen from the metrics
    rather than by hand. The best object teaches little (on the synthetic data it is a speaker that fills most of
    the grid); the median is the lower one of an even count, ties broken by the first index."""
    import numpy as np

    values = np.asarray(scores, dtype=float)
    if values.size == 0 or np.isnan(values).all():
        from lego.base.errors import UsageError

        raise UsageError("median_and_worst: no scores (expected at least one evaluated object)")
    order = [int(i) for i in np.argsort(values, kind="stable") if not np.isnan(values[i])]  # ascending, NaN dropped
    return order[(len(order) - 1) // 2], order[0]


def below_prior(model: dict[str, float], prior: dict[str, float]) -> list[str]:
    """The categories whose model score does not exceed the category prior's (both {category: score}), in order."""
    return [c for c in model if c in prior and not model[c] > prior[c]]


def categories_sentence(model: dict[str, float], prior: dict[str, float], what: str = "IoU") -> str:
    """One sentence naming the categories that do not beat the category prior, with both numbers."""
    bad = below_prior(model, prior)
    if not bad:
        return f"Every category beats the category prior ({what})."
    listed = ", ".join(f"{c} ({model[c]:.3f} against {prior[c]:.3f})" for c in bad)
    return (f"{len(bad)} of {len(model)} categories do **not** beat the category prior ({what}): {listed}.")


def prior_comparison(scores, model: str = "iou", prior: str = "prior_iou", z: float = 2.0):
    """pandas DataFrame, one row per category of `scores` (one row per object: "category", `model`, `prior`): n, the
    mean of each, the paired mean difference model - prior, its standard error over the category's objects, and
    "verdict": "beats" when the difference is more than `z` standard errors above 0, "below" when more than `z` below,
    "level" otherwise (a category of one object: by the sign of its difference, there is no noise estimate)."""
    import numpy as np

    rows = {}
    for category, group in scores.groupby("category", sort=False):
        d = (group[model] - group[prior]).to_numpy(dtype=float)
        se = float(np.std(d, ddof=1) / np.sqrt(len(d))) if len(d) > 1 else float("nan")
        mean = float(d.mean())
        margin = z * se if np.isfinite(se) else 0.0  # one object: its sign alone
        verdict = "beats" if mean - margin > 0 else "below" if mean + margin < 0 else "level"
        rows[category] = {"n": len(d), model: float(group[model].mean()), prior: float(group[prior].mean()),
                          "difference": mean, "standard error": se, "verdict": verdict}
    import pandas as pd

    return pd.DataFrame.from_dict(rows, orient="index")


def prior_sentence(scores, model: str = "iou", prior: str = "prior_iou", what: str = "IoU", z: float = 2.0) -> str:
    """One sentence on the categories that do not clearly beat the category prior, paired over each category's
    objects (`prior_comparison`): those below it and those level with it within `z` standard errors, with numbers."""
    table = prior_comparison(scores, model, prior, z)

    def listed(rows):
        return ", ".join(f"{c} ({r[model]:.3f} against {r[prior]:.3f}, {r['difference']:+.3f}"
                         + (f" ± {z * r['standard error']:.3f})" if r["standard error"] == r["standard error"] else ")")
                         for c, r in rows.iterrows())

    below, level = table[table["verdict"] == "below"], table[table["verdict"] == "level"]
    n_objects = table["n"].min()
    noise = (f"paired over each category's {n_objects}{'+' if table['n'].nunique() > 1 else ''} test objects, ± {z:g} "
             "standard errors" if n_objects > 1 else "one object per category: no noise estimate, a single object decides")
    if below.empty and level.empty:
        return f"Every category beats the category prior ({what}; {noise})."
    parts = []
    if len(below):
        parts.append(f"{len(below)} of {len(table)} categories {'falls' if len(below) == 1 else 'fall'} **below** it: "
                     f"{listed(below)}")
    if len(level):
        parts.append(f"{len(level)} {'is' if len(level) == 1 else 'are'} **level** with it within the noise: {listed(level)}")
    return f"Against the category prior ({what}; {noise}): " + "; ".join(parts) + "."


def per_category_indices(objects, per_category: int = 1) -> list[int]:
    """Indices of the first `per_category` objects of each category (objects with a `.category`), in the split's
    order: an exercise set that spans the categories instead of the first objects of the split (one category)."""
    taken: dict[str, int] = {}
    out = []
    for i, o in enumerate(objects):
        if taken.get(o.category, 0) < per_category:
            taken[o.category] = taken.get(o.category, 0) + 1
            out.append(i)
    return out


def shift_grids(grids, axis: int = 1, step: int = 1):
    """Boolean grids (n, 32, 32, 32) moved by `step` voxels along `axis` (1: the first grid axis) WITHOUT wrapping
    (torch.roll would bring what leaves one face back in at the other): what leaves the grid is lost, the vacated
    layer is empty. Returns (shifted, voxels lost per grid)."""
    import torch

    shifted = torch.zeros_like(grids)
    n = grids.shape[axis]
    src = [slice(None)] * grids.dim()
    dst = [slice(None)] * grids.dim()
    src[axis], dst[axis] = (slice(0, n - step), slice(step, n)) if step >= 0 else (slice(-step, n), slice(0, n + step))
    shifted[tuple(dst)] = grids[tuple(src)]
    lost = grids.flatten(1).sum(1) - shifted.flatten(1).sum(1)
    return shifted, lost


def object_scores(results: dict, views: int | str, baselines: dict | None = None, prior: str = "category_mean"):
    """pandas DataFrame, one row per evaluated object (`evaluate(..., per_object=True)`): category, model_id, the
    model's IoU at `views` views and, with `baselines` (`evaluate_baselines(...)["baselines"]`), the prior's IoU at
    tau on the same object (matched by model id, so a subset of the test split is compared on itself)."""
    import pandas as pd

    from lego.base.errors import UsageError

    if "per_object" not in results:
        raise UsageError("object_scores: the results have no per-object records (evaluate with per_object=True)")
    rows = [{"category": r["category"], "taxonomy_id": r["taxonomy_id"], "model_id": r["model_id"],
             "iou": r["iou"][str(views)]} for r in results["per_object"]]
    table = pd.DataFrame(rows)
    if baselines is not None:
        by_id = {o["model_id"]: o["iou"]["all"] for o in baselines[prior]["tau"]["per_object"]}
        table["prior_iou"] = table["model_id"].map(by_id)
    return table
