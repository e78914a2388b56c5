"""How many of a model's parts are visible blocks: per query, on one split, at one view count.

    python scripts/part_activity.py --ckpt RUN/model.pt --data data/synthetic-small [--split val] [--views 4]
        [--max-objects N]

For scheme "lego" checkpoints. A part is *visible* in an object where it alone reaches tau somewhere
(`lego.viz.figures.part_summary`: not one of its "faint" parts). Prints, per query, the share of objects in
which it is visible and its mean maximum; then the mean number of visible parts per object and the block
coverage (`lego.compute.metrics.block_coverage`). results/TUNING.md uses it to show where block coverage comes from.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
import torch

from lego.base.errors import LegoError, UsageError
from lego.engine.checkpoint import load_model
from lego.engine.evaluate import batch_outputs, coverage, eval_loader
from lego.viz.figures import part_summary


def report(args: argparse.Namespace) -> None:
    torch.set_num_threads(1)
    model, cfg = load_model(args.ckpt)
    if cfg.scheme != "lego":
        raise UsageError(f"{args.ckpt}: scheme {cfg.scheme!r} has no parts (expected scheme 'lego')")
    loader, n = eval_loader(cfg, args.data, args.views, split=args.split, max_objects=args.max_objects, num_workers=0)
    maxima, visible, covered = [], [], []
    for batch in loader:
        out = batch_outputs(model, batch, [args.views])[args.views]
        covered.append(coverage(out, cfg.threshold))
        for i in range(len(out["volume"])):
            summary = part_summary(out["factors"], cfg.threshold, index=i)
            maxima.append(summary["max"])
            visible.append(summary["voxels_at_tau"] > 0)
    maxima, visible = np.stack(maxima), np.stack(visible)  # (objects, q)
    print(f"{args.ckpt}: {n} {args.split} objects, {args.views} views, tau {cfg.threshold}")
    print("query  visible in (share of objects)  mean maximum")
    for q in range(maxima.shape[1]):
        print(f"{q:>5}  {visible[:, q].mean():>29.2f}  {maxima[:, q].mean():>12.3f}")
    print(f"visible parts per object: {visible.sum(1).mean():.2f} of {maxima.shape[1]}; "
          f"block coverage {torch.cat(covered).nanmean().item():.3f}")



def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ckpt", required=True)
    ap.add_argument("--data", required=True)
    ap.add_argument("--split", default="val")
    ap.add_argument("--views", type=int, default=4)
    ap.add_argument("--max-objects", type=int, default=None)
    try:
        report(ap.parse_args())
    except LegoError as err:  # one line and the error's exit status, as `python -m lego` does
        print(f"scripts/part_activity.py: error: {err}", file=sys.stderr)
        return err.exit_code
    return 0


if __name__ == "__main__":
    sys.exit(main())
