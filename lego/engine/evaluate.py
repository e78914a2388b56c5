"""Evaluation at many view counts (§4.1): IoU at tau = cfg.threshold and F-score@1%, per category and overall.

Protocol: every test object gets a fixed, nested view order (`lego.data.eval_dataset`), so its
k-view input is the first k views. For -M the backbone runs once per view of an object: the tokens
of all max(views) views are computed once (`model.embed_views`) and each view count decodes its
own prefix (`model.decode(tokens[:, :k])`). Views are embedded independently, so this gives the
same volumes as running `model(images[:, :k])` from scratch, for a fraction of the cost
(benchmarks/bench_eval.py). -S is evaluated on 1 view (more views concatenate patch tokens).
A model on a pretrained stem (stem="pretrained") can also be evaluated on that stem's cached test
features (`evaluate_features`): the same views, the same image pipeline and the same frozen stem, so
the same volumes up to float rounding, without decoding a PNG or running the stem (the sweep's path).

Results (`evaluate(...)` returns, `write_results` writes FILE.json + FILE.csv + FILE.md, atomically):
    {"meta": {...},
     "views": [1, 2, ...],
     "overall": {"1": {"n": int, "iou": sample-weighted mean (Pix2Vox's number),
                       "iou_category_mean": mean of the category means, "fscore": ..., "fscore_category_mean": ...}},
     "per_category": {"1": {"chair": {"taxonomy_id": "03001627", "n": int, "iou": ..., "fscore": ...}, ...}},
     "per_object": [{"taxonomy_id", "model_id", "category", "iou": {"1": ...}, "fscore": {"1": ...},
                     "block_coverage": {"1": ...}, "iou_at": {"0.2": {"1": ...}, ...}, "fscore_ceiling": ...}]
                    (optional)}
"iou_at": each object's IoU at every tau of `lego.compute.scoring.ROBUSTNESS_THRESHOLDS`, the input of the
threshold-robustness check (`lego.experiments.robustness`); "fscore_ceiling": the F-score@1% of the object's ground truth
against itself (`lego.compute.metrics.fscore_ceiling`), what a perfect prediction scores (with the F-score only).
"block_coverage" (overall and per category): the mean over objects of `lego.compute.metrics.block_coverage` at tau,
the share of predicted occupied voxels inside a part that is itself >= tau; objects with nothing predicted
are left out of the mean; None for the naive schemes (they have no parts).
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import time
from pathlib import Path
from typing import Any, Iterable, Sequence

import torch

from lego.base import atomic
from lego.base.config import LegoConfig
from lego.base.errors import DataError, UsageError
from lego.base.views import DEFAULT_VIEWS, parse_views
from lego.compute.scoring import (  # noqa: F401
    FSCORE_THRESHOLD,
    ROBUSTNESS_THRESHOLDS,
    ceiling,
    coverage,
    iou_at,
    results_dict,  # (FSCORE_THRESHOLD, summarize: re-exported)
    score,
    summarize,
)


# ------------------------------------------------------------------------------------ predictions
@torch.no_grad()
def volumes_for_views(model, images: torch.Tensor, views: Sequence[int], *, reuse_features: bool = True
                      ) -> dict[int, torch.Tensor]:
    """images (b, V, 3, S, S) with V >= max(views) -> {k: volume (b, n, n, n) from the first k views}.

    reuse_features=True embeds the V views once and decodes each prefix of tokens; False runs the
    whole model for every k (the reference to check it against).
    """
    if max(views) > images.shape[1]:
        raise UsageError(f"view count {max(views)}: the batch holds only {images.shape[1]} views")
    return {k: out["volume"] for k, out in outputs_for_views(model, images, views, reuse_features=reuse_features).items()}


@torch.no_grad()
def outputs_for_views(model, images: torch.Tensor, views: Sequence[int], *, reuse_features: bool = True
                      ) -> dict[int, dict]:
    """As `volumes_for_views`, but {k: the model's whole output dict (volume, factors, ...)}."""
    if max(views) > images.shape[1]:
        raise UsageError(f"view count {max(views)}: the batch holds only {images.shape[1]} views")
    if reuse_features:
        tokens = model.embed_views(images[:, : max(views)])  # (b, V, t, d)
        return {k: model.decode(tokens[:, :k]) for k in views}
    return {k: model(images[:, :k]) for k in views}


@torch.no_grad()
def batch_outputs(model, batch: dict, views: Sequence[int], *, reuse_features: bool = True,
                  device: str | torch.device = "cpu") -> dict[int, dict]:
    """{k: output dict from the first k views} of one batch: of images (b, V, 3, S, S), or of a pretrained
    stem's cached features (b, V, c, h, w) under "features" (the frozen stem's output on those images)."""
    if "features" in batch:
        features = batch["features"].to(device)
        if max(views) > features.shape[1]:
            raise UsageError(f"view count {max(views)}: the batch holds only {features.shape[1]} views")
        tokens = model.embedding.from_features(features[:, : max(views)])  # (b, V, t, d)
        return {k: model.decode(tokens[:, :k]) for k in views}
    return outputs_for_views(model, batch["images"].to(device), views, reuse_features=reuse_features)


def evaluate_batches(model, cfg: LegoConfig, batches: Iterable[dict], views: Sequence[int], *,
                     reuse_features: bool = True, with_fscore: bool = True, threshold: float | None = None,
                     device: str | torch.device = "cpu", progress: bool = False, total: int | None = None
                     ) -> list[dict[str, Any]]:
    """Per-object records over `batches` (the batch contract with >= max(views) nested views, of images or of
    cached stem features: `batch_outputs`)."""
    from lego.base.progress import progress as progress_bar

    tau = cfg.threshold if threshold is None else threshold
    model = model.to(device).eval()
    records: list[dict[str, Any]] = []
    for batch in progress_bar(batches, total=total, enabled=progress, desc="eval", unit="batch"):
        outs = batch_outputs(model, batch, views, reuse_features=reuse_features, device=device)
        scores = {k: score(o["volume"], batch["volume"], tau, with_fscore=with_fscore) for k, o in outs.items()}
        cover = {k: coverage(o, tau) for k, o in outs.items()}
        at_tau = {k: iou_at(o["volume"], batch["volume"], ROBUSTNESS_THRESHOLDS) for k, o in outs.items()}
        top = ceiling(batch["volume"]) if with_fscore else None  # (b,): independent of the view count
        for i in range(batch["volume"].shape[0]):
            records.append({
                "taxonomy_id": batch["taxonomy_id"][i], "model_id": batch["model_id"][i],
                "category": batch["category"][i],
                "iou": {str(k): float(s[0][i]) for k, s in scores.items()},
                "fscore": {str(k): float(s[1][i]) for k, s in scores.items()} if with_fscore else None,
                "block_coverage": ({str(k): float(c[i]) for k, c in cover.items()}
                                   if all(c is not None for c in cover.values()) else None),
                "iou_at": {f"{t:g}": {str(k): float(a[t][i]) for k, a in at_tau.items()} for t in ROBUSTNESS_THRESHOLDS},
                "fscore_ceiling": None if top is None else float(top[i]),
            })
    return records


def check_views(dataset, n_views: int, data_root) -> None:
    """UsageError when `n_views` is more than the renderings per object; DataError naming the first object (and
    file) that lacks one of its first `n_views` views."""
    if n_views > dataset.n_renderings:
        raise UsageError(f"--views {n_views}: more than the {dataset.n_renderings} views per object in "
                         f"{data_root}; expected at most {dataset.n_renderings}")
    present = dataset.views_present(n_views)
    counts = {count for count, _ in present}
    if len(counts) == 1 and 0 < min(counts) < n_views:  # every object has the same fewer views: the dataset's count
        have = min(counts)
        raise UsageError(f"--views {n_views}: more than the {have} views per object in {data_root}; expected at "
                         f"most {have}")
    short = next(((o, path) for o, (count, path) in zip(dataset.objects, present) if path is not None), None)
    if short is not None:
        o, path = short
        raise DataError(f"{path}: missing, a view of object {o.taxonomy_id}/{o.model_id} of split {dataset.split!r}; "
                        f"expected its first {n_views} renderings (--views up to {n_views})")


def eval_loader(cfg: LegoConfig, data_root: str | os.PathLike, n_views: int, *, split: str = "test",
                max_objects: int | None = None, batch_size: int | None = None, num_workers: int | None = None):
    """(loader, n_objects) over `split` with `n_views` fixed nested views per object (test pipeline)."""
    from lego.data import eval_dataset, make_loader
    from lego.data.layout import check_data_root, check_split_lists

    check_data_root(data_root)
    check_split_lists(data_root)  # a test object also in train would be scored on what it was trained on
    if max_objects is not None and max_objects < 1:
        raise UsageError(f"--max-objects {max_objects}: expected a positive count")
    if batch_size is not None and batch_size < 1:
        raise UsageError(f"--batch-size {batch_size}: expected a positive number of objects per batch")
    ds = eval_dataset(data_root, cfg.image_size, 1, split=split)
    if len(ds) == 0:
        raise DataError(f"{data_root}: split {split!r} has no objects (expected a non-empty {split} list)")
    if max_objects is not None:
        ds.objects = ds.objects[:max_objects]
    check_views(ds, n_views, data_root)
    ds = eval_dataset(data_root, cfg.image_size, n_views, split=split)
    if max_objects is not None:
        ds.objects = ds.objects[:max_objects]
    bs = batch_size or min(cfg.batch_size, 32)
    loader = make_loader(ds, bs, n_views, seed=cfg.seed, shuffle=False, drop_last=False,
                         num_workers=cfg.num_workers if num_workers is None else num_workers, rank=0, world_size=1)
    return loader, len(ds)


def evaluate(model, cfg: LegoConfig, data_root: str | os.PathLike, views: Sequence[int] = DEFAULT_VIEWS, *,
             split: str = "test", max_objects: int | None = None, reuse_features: bool = True,
             with_fscore: bool = True, threshold: float | None = None, batch_size: int | None = None,
             device: str | torch.device | None = None, progress: bool = False, per_object: bool = False,
             meta: dict[str, Any] | None = None) -> dict[str, Any]:
    """Evaluate `model` on `split` of `data_root` at each view count; returns the results dict (module doc)."""
    views = parse_views(views)
    device = device or ("cuda" if torch.cuda.is_available() else "cpu")
    if cfg.eval_pipeline == "public":  # an imported authors' model: the public eval.py's protocol (lego.engine.official)
        from lego.engine.official import evaluate_public

        return evaluate_public(model, cfg, data_root, views, split=split, max_objects=max_objects,
                               with_fscore=with_fscore, threshold=threshold, device=device, progress=progress,
                               batch_size=batch_size or 4, per_object=per_object, meta=meta)
    loader, n = eval_loader(cfg, data_root, max(views), split=split, max_objects=max_objects, batch_size=batch_size)
    start = time.perf_counter()
    records = evaluate_batches(model, cfg, loader, views, reuse_features=reuse_features, with_fscore=with_fscore,
                               threshold=threshold, device=device, progress=progress, total=len(loader))
    return results_dict({"data_root": str(data_root), "split": split, "n_objects": n, "views": list(views),
                         "threshold": cfg.threshold if threshold is None else threshold,
                         "fscore_threshold": FSCORE_THRESHOLD, "variant": cfg.variant, "scheme": cfg.scheme,
                         "reuse_features": reuse_features, "seconds": round(time.perf_counter() - start, 3),
                         **(meta or {})}, records, views, per_object)


def feature_batches(features, n_views: int, batch_size: int, max_objects: int | None = None) -> Iterable[dict]:
    """Batches of a non-train split's cached stem features (`lego.engine.stem.FeatureDataset`): every object with
    its first `n_views` views, in the split's order: the images `eval_loader` gives, as features."""
    n = len(features) if max_objects is None else min(len(features), max_objects)
    for start in range(0, n, batch_size):
        yield features.load_batch(list(range(start, min(n, start + batch_size))), n_views)


def evaluate_features(model, cfg: LegoConfig, features, views: Sequence[int] = DEFAULT_VIEWS, *,
                      data_root: str | os.PathLike | None = None, max_objects: int | None = None,
                      with_fscore: bool = True, threshold: float | None = None, batch_size: int | None = None,
                      device: str | torch.device = "cpu", per_object: bool = False,
                      meta: dict[str, Any] | None = None) -> dict[str, Any]:
    """`evaluate` on a pretrained stem's cached features of one split (`lego.engine.stem.FeatureDataset`, e.g.
    `PretrainedStem.features("test")`) instead of its images. The caller checks that `model`'s stem is the
    stem that made them (`lego.jobs.model_cache.cached_test_features`); the results dict says which features were used."""
    views = parse_views(views)
    available = features.n_renderings
    if max(views) > available:
        raise UsageError(f"--views {max(views)}: more than the {available} views per object in the cached features")
    bs = batch_size or min(cfg.batch_size, 32)
    n = len(features) if max_objects is None else min(len(features), max_objects)
    start = time.perf_counter()
    records = evaluate_batches(model, cfg, feature_batches(features, max(views), bs, max_objects), views,
                               with_fscore=with_fscore, threshold=threshold, device=device)
    return results_dict({"data_root": str(data_root), "split": features.split, "n_objects": n, "views": list(views),
                         "threshold": cfg.threshold if threshold is None else threshold,
                         "fscore_threshold": FSCORE_THRESHOLD, "variant": cfg.variant, "scheme": cfg.scheme,
                         "inputs": "cached stem features", "stem_hash": features.meta.get("stem_hash"),
                         "reuse_features": True, "seconds": round(time.perf_counter() - start, 3),
                         **(meta or {})}, records, views, per_object)


# ------------------------------------------------------------------------------------ writers


def _fmt(x: float | None) -> str:
    return "" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.4f}"


def table_rows(results: dict[str, Any]) -> list[dict[str, Any]]:
    """Long-format rows: one per (view count, category), plus the two overall means per view count."""
    rows = []
    for key in map(str, results["views"]):
        for name, c in sorted(results["per_category"][key].items()):
            rows.append({"views": int(key), "category": name, "taxonomy_id": c["taxonomy_id"], "n_objects": c["n"],
                         "iou": c["iou"], "fscore": c.get("fscore")})
        o = results["overall"][key]
        rows.append({"views": int(key), "category": "mean (samples)", "taxonomy_id": "", "n_objects": o["n"],
                     "iou": o["iou"], "fscore": o.get("fscore")})
        rows.append({"views": int(key), "category": "mean (categories)", "taxonomy_id": "", "n_objects": o["n"],
                     "iou": o["iou_category_mean"], "fscore": o.get("fscore_category_mean")})
    return rows


def to_csv(results: dict[str, Any]) -> str:
    out = io.StringIO()
    writer = csv.DictWriter(out, fieldnames=["views", "category", "taxonomy_id", "n_objects", "iou", "fscore"])
    writer.writeheader()
    for row in table_rows(results):
        writer.writerow({**row, "iou": _fmt(row["iou"]), "fscore": _fmt(row["fscore"])})
    return out.getvalue()


def to_markdown(results: dict[str, Any], title: str | None = None) -> str:
    """Two tables like the paper's Table 1: IoU and F-score@1%, categories x view counts."""
    keys = list(map(str, results["views"]))
    cats = sorted(results["per_category"][keys[0]])
    lines = [f"# {title}", ""] if title else []
    meta = results.get("meta", {})
    lines.append(f"split `{meta.get('split', '?')}`, {meta.get('n_objects', '?')} objects, "
                 f"IoU at tau = {meta.get('threshold', '?')}, F-score@1%")
    for metric, label in (("iou", "IoU"), ("fscore", "F-score@1%")):
        if metric == "fscore" and "fscore" not in results["overall"][keys[0]]:
            continue
        lines += ["", f"## {label}", "", "| category | " + " | ".join(f"{k} view{'s' * (k != '1')}" for k in keys) + " |",
                  "|---|" + "---:|" * len(keys)]
        for c in cats:
            lines.append(f"| {c} | " + " | ".join(_fmt(results["per_category"][k][c].get(metric)) for k in keys) + " |")
        lines.append("| **mean (samples)** | " + " | ".join(_fmt(results["overall"][k].get(metric)) for k in keys) + " |")
        lines.append("| **mean (categories)** | "
                     + " | ".join(_fmt(results["overall"][k].get(f"{metric}_category_mean")) for k in keys) + " |")
    return "\n".join(lines) + "\n"


def undefined_values(data: Any, where: str = "") -> list[str]:
    """Where `data` (nested dicts and lists) holds NaN or infinite floats, as "overall/1/block_coverage" paths."""
    if isinstance(data, float):
        return [] if math.isfinite(data) else [where or "(top level)"]
    if isinstance(data, dict):
        return [p for k, v in data.items() for p in undefined_values(v, f"{where}/{k}" if where else str(k))]
    if isinstance(data, (list, tuple)):
        return [p for i, v in enumerate(data) for p in undefined_values(v, f"{where}/{i}" if where else str(i))]
    return []


def json_safe(data: Any) -> Any:
    """`data` with every NaN or infinite float replaced by None: valid JSON (bare NaN is not), read as null."""
    if isinstance(data, float):
        return data if math.isfinite(data) else None
    if isinstance(data, dict):
        return {k: json_safe(v) for k, v in data.items()}
    if isinstance(data, (list, tuple)):
        return [json_safe(v) for v in data]
    return data


def undefined_warning(results: dict[str, Any]) -> str | None:
    """One line saying which results are undefined (written as null), or None when all are numbers."""
    where = undefined_values(results)
    if not where:
        return None
    more = f" and {len(where) - 1} more" if len(where) > 1 else ""
    return (f"{len(where)} result value(s) are undefined (NaN: e.g. block coverage where no object predicted a "
            f"voxel) and are written as null: {where[0]}{more}")


def write_results(results: dict[str, Any], path: str | os.PathLike, title: str | None = None) -> dict[str, Path]:
    """FILE.json plus FILE.csv and FILE.md next to it, each written atomically; returns the paths. Undefined values
    (NaN) are null in the JSON (`json_safe`; `undefined_warning` says which) and empty in the CSV and tables."""
    path = Path(path)
    if path.suffix.lower() != ".json":
        raise UsageError(f"--out {path}: expected a .json file name (the .csv and .md go next to it)")
    return {
        "json": atomic.write_text(path, json.dumps(json_safe(results), indent=2, sort_keys=False, allow_nan=False)
                                  + "\n"),
        "csv": atomic.write_text(path.with_suffix(".csv"), to_csv(results)),
        "md": atomic.write_text(path.with_suffix(".md"), to_markdown(results, title)),
    }
