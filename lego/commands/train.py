"""`python -m lego train --preset NAME --data DIR --out RUN_DIR [--set key=value ...] [--resume]`.

Writes RUN_DIR/{config.json, metrics.csv, checkpoints/last.ckpt, model.pt} (see lego.train).
"""

from __future__ import annotations


def register(sub) -> None:
    from lego.cli import add_config_args

    p = sub.add_parser("train", help="train LegoFormer on a dataset in the 3D-R2N2 layout")
    add_config_args(p)
    p.add_argument("--data", required=True, metavar="DIR", help="dataset root (ShapeNet.json, ShapeNetRendering/, ShapeNetVox32/)")
    p.add_argument("--out", required=True, metavar="RUN_DIR", help="run folder to create (or continue with --resume)")
    p.add_argument("--resume", action="store_true", help="continue from RUN_DIR/checkpoints/last.ckpt")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (e.g. in log files)")
    p.set_defaults(func=run)


def run(args) -> int:
    import json

    from lego.cli import config_from_args
    from lego.train import fit

    cfg = config_from_args(args)
    path = fit(cfg, args.data, args.out, resume=args.resume, preset=args.preset, progress=not args.no_progress)
    print(json.dumps({"model": str(path), "run_dir": str(args.out)}))
    return 0
