"""`python -m lego info`: the resolved config and parameter counts of a preset, as one JSON object."""

from __future__ import annotations

import json


def register(sub) -> None:
    from lego.commands.cli import add_config_args

    p = sub.add_parser("info", help="print a preset's resolved config and parameter counts as JSON")
    add_config_args(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from lego.commands.cli import config_from_args
    from lego.model import count_parameters
    from lego.model.legoformer import meta_model

    cfg = config_from_args(args)
    # counted on the meta device: nothing allocated, and no ImageNet weights downloaded for pretrained_backbone
    total, trainable = count_parameters(meta_model(cfg))
    print(json.dumps({"preset": args.preset, "params_total": total, "params_trainable": trainable,
                      "config": cfg.to_dict()}, indent=2))
    return 0
