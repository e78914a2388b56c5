"""Evaluation at view counts 1..20 with backbone-feature reuse vs from scratch.

Random-weight LegoFormer (backbone weights None, i.e. no download), random images and random
ground truth; prints one JSON object: the time of the full 1..20 table each way, the speed-up,
and whether every metric is identical.

    .venv/bin/python benchmarks/bench_eval.py [--preset paper-m] [--objects 3] [--views 20] [--device cpu]
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import torch

from lego.base.presets import resolve
from lego.engine.evaluate import score, volumes_for_views
from lego.model import build_model


def run_table(model, images, gt, views, reuse, threshold, with_fscore):
    """Metrics of every object at every view count, the objects as one batch (as `lego eval` batches them:
    a decode streams all transformer weights, so it costs about the same for 1 or 32 objects)."""
    start = time.perf_counter()
    table = {}
    vols = volumes_for_views(model, images, views, reuse_features=reuse)
    for k, v in vols.items():
        iou, f = score(v, gt, threshold, with_fscore=with_fscore)
        for i in range(images.shape[0]):
            table[(i, k)] = (float(iou[i]), None if f is None else float(f[i]))
    if images.is_cuda:
        torch.cuda.synchronize()
    return time.perf_counter() - start, table


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="paper-m")
    ap.add_argument("--objects", type=int, default=3)
    ap.add_argument("--views", type=int, default=20, help="the table covers 1..VIEWS views")
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    ap.add_argument("--fscore", action="store_true", help="also F-score@1% (the same for both; adds equal time)")
    args = ap.parse_args()

    torch.manual_seed(0)
    cfg = resolve(args.preset, ["pretrained_backbone=false"])
    model = build_model(cfg).to(args.device).eval()
    s = cfg.image_size
    images = torch.randn(args.objects, args.views, 3, s, s, device=args.device)
    gt = (torch.rand(args.objects, cfg.n_vox, cfg.n_vox, cfg.n_vox) > 0.7).float()
    views = list(range(1, args.views + 1))
    with torch.no_grad():  # warm-up (allocator, cuDNN autotuning)
        volumes_for_views(model, images[:1, :2], [1, 2], reuse_features=True)
    t_reuse, reused = run_table(model, images, gt, views, True, cfg.threshold, args.fscore)
    t_scratch, scratch = run_table(model, images, gt, views, False, cfg.threshold, args.fscore)
    print(json.dumps({
        "preset": args.preset, "device": args.device, "gpu": torch.cuda.get_device_name() if args.device == "cuda" else None,
        "cpu_threads": torch.get_num_threads(), "machine": platform.node(), "objects": args.objects,
        "views": f"1..{args.views}", "image_size": s, "fscore": args.fscore,
        "backbone_views_reuse": args.objects * args.views, "backbone_views_scratch": args.objects * sum(views),
        "seconds_reuse": round(t_reuse, 3), "seconds_scratch": round(t_scratch, 3),
        "speedup": round(t_scratch / t_reuse, 2), "identical_metrics": reused == scratch,
    }))


if __name__ == "__main__":
    main()
