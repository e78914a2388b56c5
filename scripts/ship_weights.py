"""Ship a trained model of the cache as the tutorials' weights: weights/small-shared-seed0.pt and its JSON.

    .venv/bin/python scripts/ship_weights.py runs/models/m-lego-q12-tv4-seed0-<digest>

The JSON records the model key, config, dataset parameters, thread counts and the command that remakes it;
`lego.experiments.tutorial.shipped_checkpoint` loads the weights only for that model on that dataset.
"""

import argparse
import sys

from lego.base.errors import LegoError
from lego.experiments.tutorial import SHIPPED_NAME, ship_model


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("model_dir", help="runs/models/<key> (a finished model: model.pt and cache.json)")
    p.add_argument("--name", default=SHIPPED_NAME, help=f"file name under weights/ (default {SHIPPED_NAME})")
    args = p.parse_args(argv)
    try:
        out = ship_model(args.model_dir, args.name)
    except LegoError as err:
        print(f"ship_weights: {err}", file=sys.stderr)
        return 2
    print(f"wrote {out} and {out.with_suffix('.json')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
