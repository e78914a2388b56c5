"""Ablation sweeps: the grids, run ids, the shared trained-model cache, and papermill execution.

One ablation = one notebook under notebooks/ablations/ and one grid over one of its parameters:

    query_count       N_QUERIES    2, 3, 4, 6, 8, 12, 16               (Supp. Table "query count")
    train_views       TRAIN_VIEWS  2, 4, 8, 0 (= drawn from [1, 10))   (Supp. Table "training view count")
    weight_sharing    SHARE_LAYERS False, True                         (Supp. Table "weight sharing")
    decoding_schemes  SCHEME       naive, naive_nar, naive_full, lego  (Table "decoding schemes")
    main_results      VARIANT      m (trained on 8 views), s (1 view)  (Table 1 and the per-category table)

All but main_results vary one field of the paper's shared ablation configuration `BASE`
(LegoFormer-M, 12 queries, trained with 4 views), so the query-count 12 run, the train-views 4
run, the sharing-vanilla run and the schemes-lego run need the same model, and the main-results
-M run is the train-views 8 model. `ablation_config` is the one place that maps notebook
parameters to a config; the notebooks and the sweep both call it.

Run folders: results/<ablation>/<run-id>/ with notebook.ipynb (executed), config.json,
metrics.json, status.json, figures/ and scene.html. The run id is a readable slug of the grid
value and the seed plus a hash of every parameter that changes the result (`describe_run`), so
a finished run is recognised and not recomputed; a failed one is recorded in status.json with
its error while the others go on; an interrupted sweep resumes where it stopped.

Trained models are cached apart from the runs, under MODEL_CACHE (default runs/models/):
<model-key>/ is the `lego.train.fit` run folder (model.pt, checkpoints/last.ckpt, ...), plus
cache.json once training finished and eval-<hash>.json (its test results, shared by the tables
that use it). The key hashes the config (all fields but the test-time threshold), the dataset's
fingerprint and the training code's (lego/model, lego/data, lit, train, losses); the evaluation
and baseline caches hash their own code too, so a fix there is never hidden by a cached result. A
file lock (<model-key>.lock) makes concurrent runs that need the same model wait for one training;
a training that was interrupted resumes from its last checkpoint. The trivial baselines are cached
there too (baselines-<data>-<code>-<tau>.json).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import platform
import shutil
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Sequence

from lego import atomic
from lego.atomic import atomic_path
from lego.errors import DataError, UsageError

EVAL_VIEWS = "1,2,3,4,5,8,12,16,20"  # the paper's evaluation view counts
BASE = {"variant": "m", "scheme": "lego", "n_queries": 12, "train_views": 4, "share_layers": False}
MAIN_M_TRAIN_VIEWS = 8  # LegoFormer-M of the main table is trained on 8 views (§4.1)
METRICS_FORMAT = "lego-ablation-run-1"
RUN_FILES = ("metrics.json", "config.json", "status.json", "notebook.ipynb")
TINY_VIEWS = 4  # LEGO_TINY=1: evaluate at most this many views
TINY_MAX_STEPS = 5  # LEGO_TINY=1: train at most this many steps
NOTEBOOK_DIR = Path("notebooks") / "ablations"


@dataclass(frozen=True)
class Ablation:
    name: str
    param: str  # the notebook parameter the grid varies
    values: tuple  # the grid
    title: str
    paper_table: str  # results/paper/<paper_table>.csv

    @property
    def notebook(self) -> Path:
        return NOTEBOOK_DIR / f"{self.name}.ipynb"


ABLATIONS: dict[str, Ablation] = {a.name: a for a in (
    Ablation("query_count", "N_QUERIES", (2, 3, 4, 6, 8, 12, 16), "Number of queries (decomposition factors)",
             "view_count_vs_query_count"),
    Ablation("train_views", "TRAIN_VIEWS", (2, 4, 8, 0), "Training view count", "training_view_counts"),
    Ablation("weight_sharing", "SHARE_LAYERS", (False, True), "ALBERT-style weight sharing", "weight_sharing"),
    Ablation("decoding_schemes", "SCHEME", ("naive", "naive_nar", "naive_full", "lego"), "Decoding schemes",
             "comparison_decoding_schemes"),
    Ablation("main_results", "VARIANT", ("m", "s"), "Main results: LegoFormer-M and -S",
             "multi_view_comparison"),
)}


def get_ablation(name: str) -> Ablation:
    if name not in ABLATIONS:
        raise UsageError(f"unknown ablation {name!r}: expected one of {', '.join(ABLATIONS)}")
    return ABLATIONS[name]


def setting_label(ablation: str, value: Any) -> str:
    """Short readable name of one grid value: q12, tv4, tv1-10, shared, naive_nar, m."""
    if ablation == "query_count":
        return f"q{value}"
    if ablation == "train_views":
        return "tv1-10" if value == 0 else f"tv{value}"
    if ablation == "weight_sharing":
        return "shared" if value else "vanilla"
    return str(value)


# ------------------------------------------------------------------------------------ paths
def project_root() -> Path:
    """The repository this package runs from (editable install), else the working directory."""
    here = Path(__file__).resolve().parents[1]
    if (here / "pyproject.toml").is_file() and (here / NOTEBOOK_DIR).is_dir():
        return here
    return Path.cwd()


def project_path(path: str | os.PathLike) -> Path:
    """A relative path is taken from the project root, so a notebook finds data/ from any folder."""
    path = Path(os.path.expanduser(str(path)))
    return path if path.is_absolute() else project_root() / path


def default_data_dir(preset: str) -> str:
    """data/synthetic-small for the small presets, data/synthetic-tiny for the tiny ones."""
    for size in ("tiny", "small"):
        if preset.startswith(size):
            return f"data/synthetic-{size}"
    raise UsageError(f"--preset {preset}: no default dataset for it; expected --data DIR")


# ------------------------------------------------------------------------------------ configs
def variant_preset(preset: str, variant: str) -> str:
    """The preset for `variant`: for "s", paper-m -> paper-s, small -> small-s, tiny -> tiny-s when it exists."""
    from lego.config import PRESETS

    if variant != "s":
        return preset
    sibling = {"paper-m": "paper-s"}.get(preset, f"{preset}-s")
    return sibling if sibling in PRESETS else preset


def ablation_overrides(ablation: str, value: Any) -> dict[str, Any]:
    """Config overrides of one grid value: the shared BASE with one field changed."""
    if ablation == "query_count":
        return {**BASE, "n_queries": int(value)}
    if ablation == "train_views":
        return {**BASE, "train_views": int(value)}
    if ablation == "weight_sharing":
        return {**BASE, "share_layers": bool(value)}
    if ablation == "decoding_schemes":
        return {**BASE, "scheme": str(value)}
    if ablation == "main_results":
        if value == "m":
            return {**BASE, "train_views": MAIN_M_TRAIN_VIEWS}
        if value == "s":  # the -S preset's own training setup (1 view), with the paper's 12 queries
            return {"variant": "s", "scheme": "lego", "n_queries": 12, "share_layers": False, "train_views": 1,
                    "val_views": 1}
        raise UsageError(f"VARIANT={value!r}: expected m or s")
    get_ablation(ablation)
    raise AssertionError(ablation)


def ablation_config(ablation: str, preset: str, value: Any, *, seed: int = 0, max_steps: int = -1):
    """The LegoConfig of one run: `preset` (its -S sibling for VARIANT="s"), the ablation's overrides,
    the seed, and max_steps when positive (smoke tests)."""
    from lego.config import resolve

    get_ablation(ablation)
    overrides = ablation_overrides(ablation, value)
    name = variant_preset(preset, overrides["variant"]) if ablation == "main_results" else preset
    overrides["seed"] = int(seed)
    if max_steps is not None and int(max_steps) > 0:
        overrides["max_steps"] = int(max_steps)
    return resolve(name, overrides)


def parse_eval_views(text: str | Sequence[int]) -> list[int]:
    items = text.split(",") if isinstance(text, str) else list(text)
    try:
        views = sorted({int(str(v).strip()) for v in items if str(v).strip()})
    except ValueError:
        views = []
    if not views or views[0] < 1:
        raise UsageError(f"EVAL_VIEWS={text!r}: expected comma-separated positive view counts, e.g. 1,2,4,8")
    return views


def eval_views_for(cfg, text: str | Sequence[int]) -> list[int]:
    """-S is evaluated on one view (the paper's single-view setting); -M at every requested count."""
    views = parse_eval_views(text)
    return [1] if cfg.variant == "s" else views


# ------------------------------------------------------------------------------------ run ids
def _canonical(data: Any) -> str:
    return json.dumps(data, sort_keys=True, separators=(",", ":"), default=str)


def short_hash(data: Any, n: int = 10) -> str:
    return hashlib.sha256(_canonical(data).encode()).hexdigest()[:n]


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
    run_id = f"{setting_label(ablation, value)}-seed{params.get('SEED', 0)}-{digest}"
    return {"ablation": ablation, "params": key, "params_hash": digest, "run_id": run_id,
            "setting": {abl.param: value}}


def tiny_settings(data_dir: str, eval_views: str, max_steps: int) -> tuple[str, str, str, int]:
    """LEGO_TINY=1 (tests, CI): -> (PRESET, DATA_DIR, EVAL_VIEWS, MAX_STEPS) shrunk to the tiny configuration.

    A tiny synthetic dataset is kept if DATA_DIR is one; otherwise data/synthetic-tiny is used (and made
    if missing). View counts above TINY_VIEWS are dropped and training stops after TINY_MAX_STEPS.
    """
    root = project_path(data_dir)
    stamp = root / "lego_synth.json"
    small_enough = False
    if stamp.is_file():
        with contextlib.suppress(ValueError, OSError):
            small_enough = json.loads(stamp.read_text()).get("objects_per_category", 99) <= 3
    if not small_enough:
        data_dir = default_data_dir("tiny")
        ensure_synthetic(data_dir, "tiny")
    views = [v for v in parse_eval_views(eval_views) if v <= TINY_VIEWS] or [1]
    steps = TINY_MAX_STEPS if max_steps is None or int(max_steps) <= 0 else min(int(max_steps), TINY_MAX_STEPS)
    return "tiny", str(data_dir), ",".join(map(str, views)), steps


def ensure_synthetic(data_dir: str | os.PathLike, preset: str, seed: int = 0) -> Path:
    """Make the synthetic dataset `preset` at `data_dir` unless it is already there."""
    from lego.data.synth import PRESETS, generate

    return generate(project_path(data_dir), PRESETS[preset], seed, progress=False)


# ------------------------------------------------------------------------------------ files
write_json_atomic = atomic.write_json


def read_json(path: str | os.PathLike) -> dict[str, Any] | None:
    """The JSON object in `path`, or None when it is missing or unreadable (a run in progress)."""
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


@contextlib.contextmanager
def file_lock(path: str | os.PathLike):
    """An exclusive advisory lock (fcntl.flock) held for the block; other processes wait for it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a+") as handle:
        try:
            import fcntl
        except ImportError:  # not POSIX: no cross-process lock, runs may train a shared model twice
            yield
            return
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


# ------------------------------------------------------------------------------------ model cache
def data_fingerprint(data_dir: str | os.PathLike) -> str:
    """Hash of the dataset's taxonomy file (its splits) and synth stamp: the same data, the same hash."""
    from lego.data.taxonomy import TAXONOMY_FILE

    root = project_path(data_dir)
    tax = root / TAXONOMY_FILE
    if not tax.is_file():
        raise DataError(f"{root}: not a dataset, {TAXONOMY_FILE} is missing (expected a dataset in the 3D-R2N2 "
                        f"layout, e.g. `python -m lego data synth --out {data_dir} --preset small`)")
    h = hashlib.sha256(tax.read_bytes())
    stamp = root / "lego_synth.json"
    if stamp.is_file():
        h.update(stamp.read_bytes())
    return h.hexdigest()[:12]


TRAINING_CODE = ("model/*.py", "data/*.py", "lit.py", "train.py", "losses.py")  # what a trained model depends on
EVAL_CODE = ("evaluate.py", "metrics.py", "data/*.py")  # what its test results depend on
BASELINE_CODE = ("baselines.py", "evaluate.py", "metrics.py", "data/*.py")


def code_fingerprint(patterns: Sequence[str] = TRAINING_CODE) -> str:
    """Hash of the package sources matching `patterns` (relative to lego/): after a fix there, the
    cached models or results that depend on them are recomputed."""
    package = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for pattern in patterns:
        for path in sorted(package.glob(pattern)):
            h.update(path.relative_to(package).as_posix().encode() + b"\0" + path.read_bytes())
    return h.hexdigest()[:12]


def model_key(cfg, data_dir: str | os.PathLike) -> str:
    """Cache key of a trained model: a readable prefix plus a hash of the config's model identity
    (`lego.config.model_identity`), the dataset's fingerprint and the training code's."""
    from lego.config import model_identity

    train = model_identity(cfg)
    digest = short_hash({"config": train, "data": data_fingerprint(data_dir), "code": code_fingerprint()}, 12)
    tv = "tv1-10" if cfg.train_views == 0 else f"tv{cfg.train_views}"
    return f"{cfg.variant}-{cfg.scheme}-q{cfg.n_queries}-{tv}{'-shared' if cfg.share_layers else ''}-seed{cfg.seed}-{digest}"


def cached_model_path(cfg, data_dir, cache_dir) -> Path | None:
    """The trained model.pt for (cfg, data) if the cache holds a finished training, else None."""
    folder = project_path(cache_dir) / model_key(cfg, data_dir)
    if (folder / "cache.json").is_file() and (folder / "model.pt").is_file():
        return folder / "model.pt"
    return None


def train_or_load(cfg, data_dir: str | os.PathLike, cache_dir: str | os.PathLike = "runs/models", *,
                  preset: str = "custom", progress: bool = False):
    """-> (model in eval mode, info). Trains `cfg` on `data_dir` once per cache; later calls load it.

    info: {"key", "path", "reused" (bool), "train_seconds" (of the training that made it), "global_step"}.
    Concurrent callers with the same key wait on the key's file lock while one trains. A training
    interrupted midway (checkpoints/last.ckpt without cache.json) is resumed.
    """
    from lego.checkpoint import load_model
    from lego.train import fit

    cache = project_path(cache_dir)
    key = model_key(cfg, data_dir)
    folder = cache / key
    reused = True
    with file_lock(cache / f"{key}.lock"):
        record = read_json(folder / "cache.json")
        if record is None or not (folder / "model.pt").is_file():
            reused = False
            resume = (folder / "checkpoints" / "last.ckpt").is_file()
            if folder.exists() and not resume:
                shutil.rmtree(folder)  # a training that died before its first checkpoint
            start = time.perf_counter()
            fit(cfg, project_path(data_dir), folder, resume=resume, preset=preset, progress=progress,
                model_summary=False)
            record = {"key": key, "config": cfg.to_dict(), "data_dir": str(data_dir), "preset": preset,
                      "data_fingerprint": data_fingerprint(data_dir), "resumed": resume,
                      "train_seconds": round(time.perf_counter() - start, 2),
                      "finished": time.strftime("%Y-%m-%dT%H:%M:%S")}
            write_json_atomic(folder / "cache.json", record)
    model, _ = load_model(folder / "model.pt", cfg)
    from lego.checkpoint import checkpoint_info

    step = checkpoint_info(folder / "model.pt").get("global_step")
    return model, {"key": key, "path": str(folder / "model.pt"), "reused": reused,
                   "train_seconds": record.get("train_seconds"), "global_step": step}


# ------------------------------------------------------------------------------------ what a run measures
def evaluate_model(model, cfg, data_dir: str | os.PathLike, views: Sequence[int], *,
                   cache_dir: str | os.PathLike | None = None, key: str | None = None) -> dict[str, Any]:
    """`lego.evaluate.evaluate` on the test split (F-score included) -> its results dict.

    With `cache_dir` and the model's cache `key` the results are kept next to the model
    (<key>/eval-<hash>.json), so the runs of several tables that share a model evaluate it once.
    """
    from lego.evaluate import evaluate

    if cache_dir is None or key is None:
        return evaluate(model, cfg, project_path(data_dir), list(views), split="test")
    folder = project_path(cache_dir) / key
    spec = {"views": list(views), "threshold": cfg.threshold, "split": "test", "code": code_fingerprint(EVAL_CODE)}
    path = folder / f"eval-{short_hash(spec, 8)}.json"
    with file_lock(project_path(cache_dir) / f"{key}.lock"):
        results = read_json(path)
        if results is None:
            results = evaluate(model, cfg, project_path(data_dir), list(views), split="test")
            write_json_atomic(path, results)
    return results


def baselines(data_dir: str | os.PathLike, tau: float, cache_dir: str | os.PathLike = "runs/models") -> dict:
    """The trivial baselines on the test split, {name: {"threshold", "rule", "iou", "fscore",
    "per_category": {cat: {"iou", "fscore", "n"}}}} at the threshold fit on the training split
    ("best_train") and at tau, computed once per dataset and cached next to the models."""
    from lego.baselines import evaluate_baselines

    cache = project_path(cache_dir)
    path = cache / f"baselines-{data_fingerprint(data_dir)}-{code_fingerprint(BASELINE_CODE)[:8]}-tau{tau:g}.json"
    with file_lock(cache / "baselines.lock"):
        raw = read_json(path)
        if raw is None:
            raw = evaluate_baselines(project_path(data_dir), split="test", tau=tau)
            write_json_atomic(path, raw)
    out = {}
    for name, rules in raw["baselines"].items():
        for rule, r in rules.items():
            overall = r["overall"]["all"]
            out.setdefault(name, {})[rule] = {
                "threshold": r["threshold"], "iou": overall["iou"], "fscore": overall.get("fscore"),
                "iou_category_mean": overall.get("iou_category_mean"),
                "fscore_category_mean": overall.get("fscore_category_mean"),
                "per_category": {c: {"iou": v["iou"], "fscore": v.get("fscore"), "n": v["n"]}
                                 for c, v in r["per_category"]["all"].items()},
            }
    return out


def parameter_counts(cfg) -> dict[str, Any]:
    """Parameter counts of this run's model and of `paper-m` with the same share_layers (built on the
    meta device: no memory, no weights). {"run": {"total", "trainable"}, "paper_m": {...}}."""
    import torch

    from lego.config import resolve
    from lego.model import build_model, count_parameters

    out = {}
    for name, c in (("run", cfg), ("paper_m", resolve("paper-m", {"share_layers": cfg.share_layers}))):
        with torch.device("meta"):
            total, trainable = count_parameters(build_model(c))
        out[name] = {"total": total, "trainable": trainable}
    return out


MEMORY_PROBE = r"""
import json, os, sys, torch
from lego.config import LegoConfig
from lego.model import build_model
spec = json.loads(sys.argv[1])
torch.manual_seed(0)
cfg = LegoConfig.from_dict(spec["config"])
model = build_model(cfg).eval()
x = torch.randn(spec["batch"], spec["views"], 3, cfg.image_size, cfg.image_size)
def rss(field):
    for line in open("/proc/self/status"):
        if line.startswith(field):
            return int(line.split()[1]) * 1024
with torch.no_grad():
    before = rss("VmRSS:")
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")  # reset VmHWM, the peak resident set, to the current RSS
    model(x)
    peak = rss("VmHWM:")
print(json.dumps({"before": before, "peak": peak}))
"""


def inference_cost(model, cfg, *, views: int = 4, batch: int = 4, repeats: int = 5) -> dict[str, Any]:
    """Inference time and memory of one forward pass on a fixed batch (b=batch, v=views, random images).

    time: median (and min) of `repeats` timed no-grad forwards after one warm-up, in this process
    (fewer when one forward takes more than 2 s).
    memory: on CUDA, torch.cuda.max_memory_allocated during the forward minus the memory allocated
    before it; on CPU (Linux), the growth of the peak resident set (VmHWM after resetting it via
    /proc/self/clear_refs) of a fresh Python process that builds the same model (random weights) and
    runs one forward, i.e. weights excluded, activations and allocator overhead included.
    """
    import torch

    device = next(model.parameters()).device
    gen = torch.Generator().manual_seed(0)
    x = torch.randn(batch, views, 3, cfg.image_size, cfg.image_size, generator=gen).to(device)
    times = []
    with torch.no_grad():
        t = time.perf_counter()
        model(x)  # warm-up; a slow model (naive decodes 512 steps) is timed fewer times
        repeats = max(1, min(repeats, int(10.0 / max(time.perf_counter() - t, 1e-3))))
        for _ in range(repeats):
            if device.type == "cuda":
                torch.cuda.synchronize()
            t = time.perf_counter()
            model(x)
            if device.type == "cuda":
                torch.cuda.synchronize()
            times.append(time.perf_counter() - t)
    times.sort()
    out = {"batch": batch, "views": views, "repeats": repeats, "device": str(device),
           "threads": torch.get_num_threads(), "time_ms_median": 1000 * times[len(times) // 2],
           "time_ms_min": 1000 * times[0], "peak_memory_mb": None, "memory_method": None}
    if device.type == "cuda":
        torch.cuda.synchronize()
        base = torch.cuda.memory_allocated(device)
        torch.cuda.reset_peak_memory_stats(device)
        with torch.no_grad():
            model(x)
        out["peak_memory_mb"] = (torch.cuda.max_memory_allocated(device) - base) / 2**20
        out["memory_method"] = "cuda max_memory_allocated during one forward, minus the memory allocated before"
    elif sys.platform.startswith("linux"):
        spec = json.dumps({"config": cfg.to_dict(), "batch": batch, "views": views})
        proc = subprocess.run([sys.executable, "-c", MEMORY_PROBE, spec], capture_output=True, text=True,
                              timeout=600, env={**os.environ, "OMP_NUM_THREADS": str(torch.get_num_threads())})
        if proc.returncode == 0:
            probe = json.loads(proc.stdout.strip().splitlines()[-1])
            out["peak_memory_mb"] = (probe["peak"] - probe["before"]) / 2**20
            out["memory_method"] = ("CPU: growth of the peak resident set (VmHWM reset via /proc/self/clear_refs) "
                                    "of a fresh process during one no-grad forward; weights excluded")
        else:
            out["memory_method"] = f"probe failed: {(proc.stderr.strip().splitlines() or ['?'])[-1][:200]}"
    return out


def reconstruct_example(model, cfg, data_dir: str | os.PathLike, *, views: int = 4, index: int = 0):
    """-> (test item `index` with its first `views` views, the model's output dict for it, batch of one)."""
    import torch

    from lego.data import eval_dataset

    views = 1 if cfg.variant == "s" else views
    ds = eval_dataset(project_path(data_dir), cfg.image_size, views, split="test")
    item = ds[index]
    with torch.no_grad():
        out = model(item["images"][None].to(next(model.parameters()).device))
    return item, {k: ({kk: vv.cpu() for kk, vv in v.items()} if isinstance(v, dict) else v.cpu())
                  for k, v in out.items()}


def save_scene(model, cfg, data_dir: str | os.PathLike, path: str | os.PathLike, *, views: int = 4,
               index: int = 0, shared_viewer: str | os.PathLike | None = "../../assets") -> Path:
    """viz's static HTML of test object `index`: ground truth beside the reconstruction from `views` views
    (coloured by part for scheme "lego").

    The page needs no server or network. meshcat's viewer (2.3 MB of JavaScript) is inlined by viz;
    with `shared_viewer` (a folder relative to the page's, default the results folder's assets/) it is
    written there once and the page refers to it, so twenty run folders do not hold twenty copies.
    """
    from lego.viz import reconstruction_scene, save_scene_html

    item, out = reconstruct_example(model, cfg, data_dir, views=views, index=index)
    vis = reconstruction_scene(gt=item["volume"], pred=out["volume"][0], factors=out.get("factors"),
                               threshold=cfg.threshold)
    n = item["images"].shape[0]
    caption = f"{item['category']} {item['model_id']}: ground truth | reconstruction from {n} view{'s' * (n > 1)}"
    path = save_scene_html(path, vis, title=Path(path).stem, caption=caption)
    if shared_viewer is not None:
        _share_viewer(Path(path), Path(shared_viewer))
    return path


def _share_viewer(page: Path, rel_dir: Path) -> None:
    """Replace the page's inlined meshcat viewer by <script src="rel_dir/meshcat-viewer.min.js">."""
    from lego.viz.scene import VIEWER_JS

    inlined = "<script>\n" + VIEWER_JS.read_text(encoding="utf-8").replace("</script", "<\\/script") + "\n</script>"
    text = page.read_text(encoding="utf-8")
    if inlined not in text:  # viz changed how it inlines: keep the self-contained page
        return
    target = (page.parent / rel_dir).resolve() / "meshcat-viewer.min.js"
    if not target.is_file():
        with atomic_path(target) as tmp:
            shutil.copyfile(VIEWER_JS, tmp)
    src = (rel_dir / target.name).as_posix()
    atomic.write_text(page, text.replace(inlined, f'<script src="{src}"></script>'))


def ensure_data(data_dir: str | os.PathLike) -> Path:
    """The dataset root; data/synthetic-tiny and data/synthetic-small are made when missing."""
    root = project_path(data_dir)
    name = root.name
    if not root.exists() and name.startswith("synthetic-") and name[len("synthetic-"):] in ("tiny", "small"):
        ensure_synthetic(root, name[len("synthetic-"):])
    data_fingerprint(root)  # a one-line DataError unless it is a dataset
    return root


def environment() -> dict[str, Any]:
    import torch

    from lego.checkpoint import git_commit

    return {"torch": torch.__version__, "python": platform.python_version(), "cores": os.cpu_count(),
            "threads": torch.get_num_threads(), "git_commit": git_commit(), "platform": platform.platform()}


def run_metrics(run: dict[str, Any], cfg, preset: str, results: dict[str, Any], model_info: dict[str, Any],
                baseline_scores: dict[str, Any], *, extra: dict[str, Any] | None = None,
                wall_seconds: float | None = None) -> dict[str, Any]:
    """The metrics.json of one run (the collector's only input besides the paper's CSVs):
    {"format", "ablation", "run_id", "params", "params_hash", "setting", "preset", "seed", "views",
     "overall": {k: {"iou", "fscore", "iou_category_mean", "fscore_category_mean", "n"}},
     "per_category": {k: {category: {"iou", "fscore", "n"}}}, "baselines", "model", "extra", "env", ...}."""
    views = [int(k) for k in results["views"]]
    overall = {str(k): dict(results["overall"][str(k)]) for k in views}
    per_cat = {str(k): {c: {"iou": v["iou"], "fscore": v.get("fscore"), "n": v["n"]}
                        for c, v in results["per_category"][str(k)].items()} for k in views}
    return {
        "format": METRICS_FORMAT, **run, "preset": preset, "seed": cfg.seed, "config": cfg.to_dict(),
        "views": views, "overall": overall, "per_category": per_cat, "n_test_objects": results["meta"]["n_objects"],
        "threshold": results["meta"]["threshold"], "eval_seconds": results["meta"].get("seconds"),
        "baselines": baseline_scores, "model": model_info, "extra": extra or {}, "env": environment(),
        "wall_seconds": wall_seconds, "finished": time.strftime("%Y-%m-%dT%H:%M:%S"),
    }


def write_run(run_dir: str | os.PathLike, metrics: dict[str, Any], cfg, preset: str) -> Path:
    """config.json then metrics.json (last, atomically: its presence means the run finished)."""
    run_dir = project_path(run_dir)
    write_json_atomic(run_dir / "config.json", {"preset": preset, "git_commit": metrics["env"]["git_commit"],
                                                "config": cfg.to_dict()})
    return write_json_atomic(run_dir / "metrics.json", metrics)


# ------------------------------------------------------------------------------------ the sweep
@dataclass
class Run:
    ablation: str
    params: dict[str, Any]  # the notebook parameters, RUN_DIR and MODEL_CACHE included
    run_id: str
    params_hash: str
    run_dir: Path
    model_key: str | None = None

    @property
    def name(self) -> str:
        return f"{self.ablation}/{self.run_id}"


def plan(preset: str, data_dir: str, results_dir: str | os.PathLike = "results", *,
         only: Iterable[str] | None = None, seeds: int = 1, eval_views: str = EVAL_VIEWS, max_steps: int = -1,
         model_cache: str = "runs/models") -> list[Run]:
    """Every run of the requested ablations x seeds, in a fixed order (ablation, value, seed)."""
    names = list(only) if only else list(ABLATIONS)
    for n in names:
        get_ablation(n)
    if seeds < 1:
        raise UsageError(f"--seeds {seeds}: expected at least 1")
    parse_eval_views(eval_views)
    results = project_path(results_dir)
    runs = []
    for name in names:
        abl = ABLATIONS[name]
        for value in abl.values:
            for seed in range(seeds):
                params = {"PRESET": preset, "DATA_DIR": str(data_dir), "SEED": seed, "EVAL_VIEWS": eval_views,
                          "MAX_STEPS": int(max_steps), abl.param: value}
                info = describe_run(name, **params)
                run_dir = results / name / info["run_id"]
                params.update(RUN_DIR=str(run_dir), MODEL_CACHE=str(project_path(model_cache)))
                cfg = ablation_config(name, preset, value, seed=seed, max_steps=max_steps)
                runs.append(Run(name, params, info["run_id"], info["params_hash"], run_dir,
                                model_key(cfg, data_dir)))
    return runs


def run_status(run: Run) -> str:
    """"done" (metrics.json of these parameters and of this run's model), "failed" (status.json says so)
    or "pending".

    The model key holds the resolved config, the dataset's fingerprint and the training code's, so a
    finished run whose preset, data or training code has changed since is pending again, not reused.
    """
    metrics = read_json(run.run_dir / "metrics.json")
    same_model = run.model_key is None or ((metrics or {}).get("model") or {}).get("key") == run.model_key
    if metrics is not None and metrics.get("params_hash") == run.params_hash and same_model:
        return "done"
    status = read_json(run.run_dir / "status.json")
    if status is not None and status.get("status") == "failed" and status.get("params_hash") == run.params_hash:
        return "failed"
    return "pending"


def _error_line(text: str) -> str:
    """The most telling line of a papermill failure: the exception it reports, else the last line."""
    lines = [ln.strip() for ln in text.strip().splitlines() if ln.strip()]
    for ln in reversed(lines):
        if ("Error" in ln or "Exception" in ln) and not ln.startswith(("File ", "Traceback", "---")):
            return ln[:400]
    return lines[-1][:400] if lines else "unknown error"


_CHILDREN: dict[int, subprocess.Popen] = {}  # papermill processes of this sweep, by pid
_CHILDREN_LOCK = threading.Lock()


def execute(run: Run, *, threads: int | None = None, timeout: float | None = None, kernel: str = "python3",
            notebook_dir: str | os.PathLike | None = None) -> dict[str, Any]:
    """Execute the run's notebook with papermill in a child process; write status.json; return it.

    The executed notebook is RUN_DIR/notebook.ipynb. A run succeeds when papermill exits 0 and the
    notebook wrote metrics.json with this run's params_hash; otherwise status.json records the error.
    """
    nb_dir = Path(notebook_dir) if notebook_dir else project_root() / NOTEBOOK_DIR
    source = nb_dir / f"{run.ablation}.ipynb"
    run.run_dir.mkdir(parents=True, exist_ok=True)
    (run.run_dir / "metrics.json").unlink(missing_ok=True)
    started = time.strftime("%Y-%m-%dT%H:%M:%S")
    base = {"ablation": run.ablation, "run_id": run.run_id, "params_hash": run.params_hash, "params": run.params,
            "model_key": run.model_key, "started": started}
    write_json_atomic(run.run_dir / "status.json", {**base, "status": "running"})
    env = {**os.environ, "LEGO_SWEEP": "1", "PYTHONWARNINGS": "ignore::DeprecationWarning"}
    env.pop("LEGO_TINY", None)  # a sweep runs what it was asked; tests ask for tiny explicitly
    if threads:
        env.update(OMP_NUM_THREADS=str(threads), MKL_NUM_THREADS=str(threads))
    cmd = [sys.executable, "-m", "papermill", str(source), str(run.run_dir / "notebook.ipynb"),
           "-y", json.dumps(run.params), "-k", kernel, "--cwd", str(run.run_dir), "--no-progress-bar",
           "--log-level", "WARNING"]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
                            start_new_session=True)
    with _CHILDREN_LOCK:
        _CHILDREN[proc.pid] = proc
    try:
        output, _ = proc.communicate(timeout=timeout)
        rc = proc.returncode
    except subprocess.TimeoutExpired:
        _terminate(proc)
        output, rc = f"TimeoutError: run exceeded {timeout:g} s", -1
    finally:
        with _CHILDREN_LOCK:
            _CHILDREN.pop(proc.pid, None)
    wall = round(time.perf_counter() - t0, 2)
    metrics = read_json(run.run_dir / "metrics.json")
    ok = rc == 0 and metrics is not None and metrics.get("params_hash") == run.params_hash
    status = {**base, "wall_seconds": wall, "finished": time.strftime("%Y-%m-%dT%H:%M:%S"), "returncode": rc}
    if ok:
        status.update(status="ok", model_reused=metrics.get("model", {}).get("reused"),
                      train_seconds=metrics.get("model", {}).get("train_seconds"))
    else:
        if rc == 0:
            output += "\nRuntimeError: the notebook finished without writing metrics.json for these parameters"
        status.update(status="failed", error=_error_line(output), log_tail=output[-4000:])
    write_json_atomic(run.run_dir / "status.json", status)
    return status


def _terminate(proc: subprocess.Popen) -> None:
    """Stop one papermill child and its kernel (its own process group, started by us)."""
    import signal

    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(proc.pid, signal.SIGTERM)
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


def model_cached(run: Run) -> bool:
    return (Path(run.params["MODEL_CACHE"]) / str(run.model_key) / "cache.json").is_file()


def next_runnable(todo: list[Run], training: set[str]) -> Run | None:
    """The first run whose model no in-flight run is training (it would only wait on the lock)."""
    return next((r for r in todo if r.model_key is None or r.model_key not in training), None)


def relative_cost(run: Run) -> float:
    """Rough training cost of a run relative to the base model, for scheduling only: the longest runs
    start first, so that the workers finish together. The backbone's cost grows with the training
    views (0 = drawn from [1, 10): 5 on average), the decoder's with its number of outputs (512 patch
    queries for the paper's naive schemes), -S sees one view; all of it once per training step."""
    p = run.params
    abl = ABLATIONS[run.ablation]
    cfg = ablation_config(run.ablation, p["PRESET"], p[abl.param], seed=p["SEED"], max_steps=p["MAX_STEPS"])
    views = 5 if cfg.train_views == 0 else cfg.train_views
    steps = cfg.max_steps / 1000 if cfg.max_steps > 0 else 1.0  # -S presets train twice as long
    return steps * (0.5 + views / 8) * (1 + cfg.n_decoder_queries / 64)


def run_sweep(runs: list[Run], *, workers: int = 1, retry_failed: bool = True, progress: bool = True,
              timeout: float | None = None, log=print, notebook_dir: str | os.PathLike | None = None,
              threads: int | None = None) -> dict[str, Any]:
    """Execute the pending runs (and failed ones unless retry_failed=False), `workers` at a time.

    Finished runs are skipped. Runs whose model another in-flight run is training wait, so that
    each unique model is trained once while the workers stay busy with other models. Each child
    gets `threads` torch threads (default cores // workers). Ctrl-C stops the children; the next
    call resumes.
    Returns {"ok", "failed", "skipped", "wall_seconds", "runs": [status per run executed]}.
    """
    from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait

    from tqdm.auto import tqdm

    if workers < 1:
        raise UsageError(f"--workers {workers}: expected at least 1")
    start = time.perf_counter()
    states = {r.name: run_status(r) for r in runs}
    todo = [r for r in runs if states[r.name] == "pending" or (retry_failed and states[r.name] == "failed")]
    todo.sort(key=relative_cost, reverse=True)  # longest first (stable: ties keep the plan's order)
    skipped = len(runs) - len(todo)
    threads = threads or max(1, (os.cpu_count() or 1) // workers)
    executed: list[dict[str, Any]] = []
    bar = tqdm(total=len(runs), initial=skipped, desc="sweep", unit="run", disable=not progress, dynamic_ncols=True)
    training: set[str] = set()  # model keys an in-flight run may be training right now
    pool = ThreadPoolExecutor(max_workers=workers)
    inflight: dict[Any, Run] = {}
    try:
        while todo or inflight:
            while todo and len(inflight) < workers:
                pick = next_runnable(todo, training)
                if pick is None:
                    break
                todo.remove(pick)
                if pick.model_key and not model_cached(pick):
                    training.add(pick.model_key)
                inflight[pool.submit(execute, pick, threads=threads, timeout=timeout,
                                     notebook_dir=notebook_dir)] = pick
            done, _ = wait(list(inflight), return_when=FIRST_COMPLETED)
            for fut in done:
                run = inflight.pop(fut)
                training.discard(run.model_key)
                try:
                    status = fut.result()
                except Exception as err:  # a failure of the machinery itself, not of the notebook
                    status = {"ablation": run.ablation, "run_id": run.run_id, "params_hash": run.params_hash,
                              "status": "failed", "error": f"{type(err).__name__}: {err}"}
                    write_json_atomic(run.run_dir / "status.json", status)
                executed.append(status)
                if status["status"] == "ok":
                    how = "reused model" if status.get("model_reused") else "trained model"
                    msg = f"ok      {run.name} ({status['wall_seconds']:.0f} s, {how})"
                else:
                    msg = f"FAILED  {run.name}: {status.get('error')}"
                (bar.write if progress else log)(msg)
                ok = sum(s["status"] == "ok" for s in executed)
                bar.set_postfix(ok=ok, failed=len(executed) - ok, skipped=skipped, refresh=False)
                bar.update()
    except KeyboardInterrupt:
        with _CHILDREN_LOCK:
            children = list(_CHILDREN.values())
        for proc in children:
            _terminate(proc)
        raise
    finally:
        pool.shutdown(wait=False, cancel_futures=True)
        bar.close()
    ok = sum(s["status"] == "ok" for s in executed)
    return {"ok": ok, "failed": len(executed) - ok, "skipped": skipped,
            "wall_seconds": round(time.perf_counter() - start, 1), "runs": executed}


# ------------------------------------------------------------------------------------ run record
def run_record(runs: list[Run], summary: dict[str, Any], *, preset: str, seeds: int, workers: int,
               data_dir: str) -> dict[str, Any]:
    """What ran, where and how long: commit, preset, seeds, torch, cores, wall time per run and in total."""
    import torch

    from lego.checkpoint import git_commit

    this = {s["run_id"]: s for s in summary["runs"]}
    rows = []
    for r in runs:
        st = read_json(r.run_dir / "status.json") or {}
        m = read_json(r.run_dir / "metrics.json") or {}
        rows.append({"ablation": r.ablation, "run_id": r.run_id, "status": run_status(r),
                     "executed_now": r.run_id in this, "wall_seconds": st.get("wall_seconds"),
                     "model_key": r.model_key, "model_reused": (m.get("model") or {}).get("reused"),
                     "train_seconds": (m.get("model") or {}).get("train_seconds"), "error": st.get("error")})
    trained = {r["model_key"] for r in rows if r["model_reused"] is False}
    return {"git_commit": git_commit(), "command": " ".join(["python -m lego", *sys.argv[1:]]), "preset": preset, "seeds": seeds, "workers": workers, "data_dir": data_dir,
            "torch": torch.__version__, "python": platform.python_version(), "cores": os.cpu_count(),
            "platform": platform.platform(), "finished": time.strftime("%Y-%m-%dT%H:%M:%S"),
            "wall_seconds_total": summary["wall_seconds"], "runs_total": len(rows),
            "runs_ok": sum(r["status"] == "done" for r in rows), "runs_failed": sum(r["status"] == "failed" for r in rows),
            "models_trained": len(trained), "runs": rows}


def invocation_summary(record: dict[str, Any]) -> dict[str, Any]:
    """One line of the record's history: which command ran at which commit, for how long, and what it ran."""
    keys = ("command", "git_commit", "preset", "seeds", "workers", "finished", "wall_seconds_total")
    executed = [r for r in record["runs"] if r["executed_now"]]
    return {**{k: record.get(k) for k in keys}, "runs_executed": len(executed),
            "models_trained": len({r["model_key"] for r in executed if r["model_reused"] is False})}


def write_run_record(record: dict[str, Any], results_dir: str | os.PathLike = "results") -> Path:
    """results/RUN_RECORD.json and RUN_RECORD.md. The invocations of earlier sweeps into the same results
    folder are kept (`invocations`, oldest first), so e.g. adding a seed later keeps the first run's timing."""
    results = project_path(results_dir)
    previous = read_json(results / "RUN_RECORD.json") or {}
    history = list(previous.get("invocations") or ([invocation_summary(previous)] if previous.get("runs") else []))
    record = {**record, "invocations": history + [invocation_summary(record)]}
    write_json_atomic(results / "RUN_RECORD.json", record)
    lines = ["# Run record", "",
             f"- commit `{record['git_commit']}`, preset `{record['preset']}`, seeds {record['seeds']}, "
             f"workers {record['workers']}, data `{record['data_dir']}`",
             f"- torch {record['torch']}, Python {record['python']}, {record['cores']} cores, {record['platform']}",
             f"- command `{record.get('command', '')}`",
             f"- finished {record['finished']}; this invocation took {record['wall_seconds_total']:.0f} s "
             f"({record['wall_seconds_total'] / 60:.1f} min)",
             f"- {record['runs_ok']}/{record['runs_total']} runs finished, {record['runs_failed']} failed, "
             f"{record['models_trained']} models trained", ""]
    if len(record["invocations"]) > 1:
        lines += ["Every invocation into this results folder, oldest first:", "",
                  "| finished | command | commit | seeds | runs executed | models trained | wall s |",
                  "|---|---|---|---:|---:|---:|---:|"]
        for inv in record["invocations"]:
            lines.append(f"| {inv['finished']} | `{inv['command']}` | `{str(inv['git_commit'])[:7]}` | {inv['seeds']} | "
                         f"{inv['runs_executed']} | {inv['models_trained']} | {inv['wall_seconds_total']:.0f} |")
        lines.append("")
    lines += ["| ablation | run | status | wall s | model | train s |", "|---|---|---|---:|---|---:|"]
    for r in record["runs"]:
        wall = "" if r["wall_seconds"] is None else f"{r['wall_seconds']:.0f}"
        train = "" if r["train_seconds"] is None else f"{r['train_seconds']:.0f}"
        model = {True: "reused", False: "trained", None: ""}[r["model_reused"]]
        status = r["status"] + ("" if r["executed_now"] else " (earlier)") if r["status"] == "done" else r["status"]
        lines.append(f"| {r['ablation']} | `{r['run_id']}` | {status} | {wall} | {model} | {train} |")
    text = "\n".join(lines) + "\n"
    return atomic.write_text(results / "RUN_RECORD.md", text)
