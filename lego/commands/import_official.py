"""`python -m lego import-official CKPT --variant m|s --out model.pt`: the authors' published weights in our format.

CKPT is the public repository's Lightning checkpoint (`legoformer_m.ckpt` or `legoformer_s.ckpt`,
faridyagubbayli/LegoFormer, "Pre-trained models"). Every public key is mapped onto our modules
(lego.engine.official); the written model.pt holds the config that computes what the public code computes
(`lego.engine.official.official_config`) and is read by `eval`, `predict` and `lego.engine.checkpoint.load_model`.
A wrong variant, a truncated file, missing or extra keys, or tensors of another width: one line on
stderr, exit status 1, nothing written. The file is read without running code from it.
"""

from __future__ import annotations


def register(sub) -> None:
    p = sub.add_parser("import-official", help="convert the authors' LegoFormer-M/-S checkpoint into a model.pt")
    p.add_argument("ckpt", metavar="CKPT", help="the public legoformer_m.ckpt or legoformer_s.ckpt")
    p.add_argument("--variant", required=True, choices=("m", "s"), help="m: LegoFormer-M, s: LegoFormer-S")
    p.add_argument("--out", required=True, metavar="FILE.pt", help="our checkpoint to write")
    p.set_defaults(func=run)


def run(args) -> int:
    import json

    from lego.commands.preflight import not_an_input, writable_file
    from lego.engine.official import import_official

    writable_file(args.out, what="the converted model.pt")  # before the conversion: an existing folder, say
    not_an_input([args.out], [args.ckpt])
    path = import_official(args.ckpt, args.variant, args.out)
    print(json.dumps({"out": str(path), "variant": args.variant, "preset": f"official-{args.variant}"}))
    return 0
