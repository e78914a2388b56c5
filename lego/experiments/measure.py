"""What an ablation run measures besides its accuracy, and the run folder it writes.

The ablation notebooks call these: parameter counts (weight sharing), inference time and memory
(decoding schemes), one test reconstruction and its static 3D page, and `run_metrics`/`write_run`,
the metrics.json the collector builds the tables from.
"""

from __future__ import annotations

import json
import os
import platform
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from lego.base import atomic
from lego.base.atomic import atomic_path
from lego.base.paths import project_path
from lego.experiments.outputs import PER_OBJECT_FILE
from lego.experiments.robustness import CEILING_COLUMN, THRESHOLDS, iou_column

METRICS_FORMAT = "lego-ablation-run-1"


def parameter_counts(cfg) -> dict[str, Any]:
    """Parameter counts of this run's model and of `paper-m` with the same share_layers (built on the
    meta device: no memory, no weights). {"run": {"total", "trainable"}, "paper_m": {...}}."""
    import torch

    from lego.base.presets import resolve
    from lego.model import build_model, count_parameters

    out = {}
    for name, c in (("run", cfg), ("paper_m", resolve("paper-m", {"share_layers": cfg.share_layers}))):
        with torch.device("meta"):
            total, trainable = count_parameters(build_model(c))
        out[name] = {"total": total, "trainable": trainable}
    return out


MEMORY_PROBE = r"""
import json, os, sys, torch
from lego.base.config import LegoConfig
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


def environment() -> dict[str, Any]:
    import torch

    from lego.engine.checkpoint import git_commit

    return {"torch": torch.__version__, "python": platform.python_version(), "cores": os.cpu_count(),
            "threads": torch.get_num_threads(), "git_commit": git_commit(), "platform": platform.platform()}


def run_metrics(run: dict[str, Any], cfg, preset: str, results: dict[str, Any], model_info: dict[str, Any],
                baseline_scores: dict[str, Any], *, extra: dict[str, Any] | None = None,
                wall_seconds: float | None = None) -> dict[str, Any]:
    """The metrics.json of one run (the collector's only input besides the paper's CSVs):
    {"format", "ablation", "run_id", "params", "params_hash", "setting", "preset", "seed", "views",
     "overall": {k: {"iou", "fscore", "iou_category_mean", "fscore_category_mean", "n"}},
     "per_category": {k: {category: {"iou", "fscore", "block_coverage", "n"}}}, "baselines", "model", "extra", "env",
     "val_iou_at", ...} (block_coverage None for the naive schemes; val_iou_at None where the evaluation kept none)."""
    views = [int(k) for k in results["views"]]
    overall = {str(k): dict(results["overall"][str(k)]) for k in views}
    per_cat = {str(k): {c: {"iou": v["iou"], "fscore": v.get("fscore"), "block_coverage": v.get("block_coverage"),
                            "n": v["n"]}
                        for c, v in results["per_category"][str(k)].items()} for k in views}
    return {
        "format": METRICS_FORMAT, **run, "preset": preset, "seed": cfg.seed, "config": cfg.to_dict(),
        "views": views, "overall": overall, "per_category": per_cat, "n_test_objects": results["meta"]["n_objects"],
        "threshold": results["meta"]["threshold"], "eval_seconds": results["meta"].get("seconds"),
        "val_iou_at": results.get("val_iou_at"),  # {tau: {k: mean val IoU}}: the model's own tau (robustness)
        "baselines": baseline_scores, "model": model_info, "extra": extra or {}, "env": environment(),
        "wall_seconds": wall_seconds, "finished": time.strftime("%Y-%m-%dT%H:%M:%S"),
    }


# PER_OBJECT_FILE (lego.experiments.outputs): one row per (test object, view count), what the confidence intervals resample
PER_OBJECT_FIELDS = ("taxonomy_id", "model_id", "category", "views", "iou", "fscore", "block_coverage",
                     *(iou_column(t) for t in THRESHOLDS), CEILING_COLUMN)  # IoU at each robustness tau; F's ceiling


def per_object_csv(records: list[dict[str, Any]]) -> bytes:
    """Per-object records (`lego.engine.evaluate`, per_object=True) -> gzipped CSV bytes, the same bytes for the
    same records (no timestamp in the gzip header; an object's rows in ascending view count, whether its records
    come from a fresh evaluation or from the JSON evaluation cache, which stores the view counts as sorted
    strings: "1", "12", "2"); metrics rounded to 6 decimals, empty where not measured (records of an evaluation
    that kept no IoU at the robustness thresholds or no F-score ceiling: the public protocol's, older caches)."""
    import csv
    import gzip
    import io

    def cell(metric: dict | None, key: str) -> str:
        return "" if metric is None or metric.get(key) is None else f"{metric[key]:.6f}"

    taus = [f"{t:g}" for t in THRESHOLDS]

    text = io.StringIO()
    writer = csv.writer(text, lineterminator="\n")
    writer.writerow(PER_OBJECT_FIELDS)
    for r in records:
        for key in sorted(r["iou"], key=int):
            at = r.get("iou_at") or {}  # {tau: {view count: IoU}}
            top = r.get("fscore_ceiling")  # one value per object, repeated on each view count's row
            writer.writerow([r["taxonomy_id"], r["model_id"], r["category"], key, cell(r["iou"], key),
                             cell(r.get("fscore"), key), cell(r.get("block_coverage"), key),
                             *(cell(at.get(t), key) for t in taus), "" if top is None else f"{top:.6f}"])
    return gzip.compress(text.getvalue().encode(), mtime=0)


def read_per_object(path: str | os.PathLike):
    """A run's per-object metrics (its folder's per_object.csv.gz, or that file itself) as a DataFrame (columns
    PER_OBJECT_FIELDS), or None when there are none."""
    import pandas as pd

    path = project_path(path)
    path = path / PER_OBJECT_FILE if path.is_dir() else path
    if not path.is_file():
        return None
    return pd.read_csv(path, dtype={"taxonomy_id": str, "model_id": str, "category": str})


def write_run(run_dir: str | os.PathLike, metrics: dict[str, Any], cfg, preset: str,
              per_object: list[dict[str, Any]] | None = None) -> Path:
    """config.json, per_object.csv.gz (the evaluation's per-object records, when given), then metrics.json
    (last, atomically: its presence means the run finished)."""
    run_dir = project_path(run_dir)
    atomic.write_json(run_dir / "config.json", {"preset": preset, "git_commit": metrics["env"]["git_commit"],
                                                "config": cfg.to_dict()})
    if per_object is not None:
        atomic.write_bytes(run_dir / PER_OBJECT_FILE, per_object_csv(per_object))
    return atomic.write_json(run_dir / "metrics.json", metrics)


def example_indices(data_dir: str | os.PathLike, n: int = 3) -> list[int]:
    """Test-split indices of `n` objects of different categories (the first object of categories spread
    evenly over the list), so a run shows more than one kind of object."""
    from lego.data import list_objects

    first: dict[str, int] = {}
    for i, rec in enumerate(list_objects(project_path(data_dir), "test")):  # the order of eval_dataset's items
        first.setdefault(rec.category, i)
    cats = list(first)
    step = max(1, len(cats) // n)
    return [first[c] for c in cats[::step][:n]]


def save_gallery(model, cfg, data_dir: str | os.PathLike, path: str | os.PathLike, *, views: int = 4,
                 indices: list[int] | None = None) -> Path:
    """A PNG of several test objects (`lego.viz.plot_gallery`: ground truth above, the reconstruction at
    cfg.threshold below, coloured by part for scheme "lego"): the static image beside a run's scene-*.html."""
    import torch

    from lego.viz import plot_gallery

    indices = example_indices(data_dir) if indices is None else indices
    items, outs = zip(*(reconstruct_example(model, cfg, data_dir, views=views, index=i) for i in indices))
    gts = torch.stack([it["volume"] for it in items])  # (b, n, n, n)
    if all("factors" in o for o in outs):
        kw = {"factors": {k: torch.cat([o["factors"][k] for o in outs]) for k in ("z", "y", "x")}}
    else:
        kw = {"preds": torch.cat([o["volume"] for o in outs])}
    fig = plot_gallery(gts, categories=[it["category"] for it in items], threshold=cfg.threshold, **kw)
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=90)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path
