"""`python -m lego stem --preset NAME --data DIR [--set key=value ...] [--out DIR]`: make the pretrained stem.

Trains the dataset's stem once (lego.engine.stem: the shared ablation model, train split only,
cfg.stem_steps steps) and caches its features in OUT/<stem key>/ (default runs/stems, where `train --set
stem=pretrained` looks; the sweep's is its --stems); prints {"key", "folder", "stem_hash", "reused"}. OUT is
checked before any work: a folder that cannot be written, or one inside the dataset, is one line.
`train --set stem=pretrained` does the same on its own when the cache lacks it.
"""

from __future__ import annotations


def register(sub) -> None:
    from lego.commands.cli import add_config_args

    p = sub.add_parser("stem", help="pretrain the CNN stem of a preset on a dataset and cache its features")
    add_config_args(p)
    p.add_argument("--data", required=True, metavar="DIR", help="dataset root (3D-R2N2 layout)")
    p.add_argument("--out", "--cache", dest="cache", default=None, metavar="DIR",
                   help="the stem folder to write into (OUT/<stem key>/; default runs/stems, or $LEGO_RUNS_DIR/stems)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (e.g. in log files)")
    p.set_defaults(func=run)


def run(args) -> int:
    import json

    from lego.base.paths import runs_dir
    from lego.commands.cli import config_from_args
    from lego.commands.preflight import dataset_inputs, not_an_input, writable_folder
    from lego.engine.stem import ensure_stem

    cfg = config_from_args(args)
    out = writable_folder(args.cache if args.cache is not None else runs_dir() / "stems")
    not_an_input([out], dataset_inputs(args.data))
    stem = ensure_stem(cfg, args.data, out, preset=args.preset, progress=not args.no_progress)
    print(json.dumps({"key": stem.key, "folder": str(stem.folder), "stem_hash": stem.stem_hash,
                      "reused": stem.reused}))
    return 0
