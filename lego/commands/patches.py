"""`python -m lego patches --preset small --data data/synthetic-small [--seed 0]`: the decoding schemes at the
paper's 4³ patches, a supplementary table (`lego.experiments.patches`; not part of `make tables`).

Trains Naive and Naive-nAR at 512 patches of 4³ (cached like every model, under --models), reuses the
decoding-schemes ablation's Naive-Full, LegoFormer and 8³ patch models (trained here if missing), evaluates
all on the test split and measures a training step of each; writes results/decoding_patches.{md,json}.
"""

from __future__ import annotations


def register(sub) -> None:
    p = sub.add_parser("patches", help="the decoding schemes at the paper's 4^3 patches (supplementary table)")
    p.add_argument("--preset", default="small", help="config preset of the decoding-schemes ablation (default small)")
    p.add_argument("--data", default="data/synthetic-small", help="dataset root in the 3D-R2N2 layout")
    p.add_argument("--results", default="results", help="results folder (default results)")
    p.add_argument("--models", default="runs/models", help="the shared trained-model cache (default runs/models)")
    p.add_argument("--seed", type=int, default=0, help="training seed (default 0)")
    p.add_argument("--eval-views", default="1,2,3,4,5,8,12,16,20", help="evaluation view counts")
    p.add_argument("--max-steps", type=int, default=-1, help="training steps: -1 = the preset's (smoke tests)")
    p.set_defaults(func=run)


def run(args) -> int:
    from lego.base.errors import UsageError
    from lego.base.presets import PRESETS
    from lego.base.views import parse_views
    from lego.experiments import patches

    if args.preset not in PRESETS:
        raise UsageError(f"--preset {args.preset!r}: expected one of {', '.join(PRESETS)}")
    if args.seed < 0:
        raise UsageError(f"--seed {args.seed}: expected 0 or more")
    if args.max_steps == 0 or args.max_steps < -1:
        raise UsageError(f"--max-steps {args.max_steps}: expected -1 (the preset's) or a positive count")
    parse_views(args.eval_views)
    path = patches.run(args.preset, args.data, args.results, args.models, seed=args.seed,
                       eval_views=args.eval_views, max_steps=args.max_steps)
    print(path)
    return 0
