"""`python -m lego eval --ckpt CKPT --data DIR --views 1,2,3,4,5,8,12,16,20 --out FILE.json`.

IoU at tau and F-score@1% per category and overall, for each view count; writes FILE.json,
FILE.csv and FILE.md (see lego.engine.evaluate), and with --per-object FILE.per_object.csv.gz too (the per-object
file of a run folder, `lego.experiments.measure.per_object_csv`: what the intervals resample). Any dataset in the
layout can be evaluated, e.g. the confirmation test set (`data synth --confirmation`) of a model trained on the
development data; the results' meta names the evaluated dataset's fingerprint. `--baseline` instead scores the trivial baselines
(mean training grid, per-category mean grid; lego.jobs.baselines) and needs no checkpoint.
"""

from __future__ import annotations

from lego.commands.cli import add_expected_config_args, expected_config_from_args


def register(sub) -> None:
    p = sub.add_parser("eval", help="evaluate a checkpoint at several view counts (IoU, F-score@1%%)")
    p.add_argument("--ckpt", metavar="CKPT", help="model.pt or a Lightning .ckpt written by `train`")
    p.add_argument("--data", required=True, metavar="DIR", help="dataset root in the 3D-R2N2 layout")
    p.add_argument("--views", default=None, metavar="K,K,...",
                   help="view counts (default 1,2,3,4,5,8,12,16,20 for -M; 1 for -S)")
    p.add_argument("--out", required=True, metavar="FILE.json", help="results; .csv and .md are written next to it")
    p.add_argument("--split", default="test", choices=("train", "val", "test"))
    p.add_argument("--max-objects", type=int, default=None, metavar="N", help="only the first N objects")
    add_expected_config_args(p)
    p.add_argument("--threshold", type=float, default=None, help="occupancy threshold (default: the checkpoint's, 0.3)")
    p.add_argument("--no-fscore", action="store_true", help="IoU only (faster)")
    p.add_argument("--batch-size", type=int, default=None)
    p.add_argument("--device", default=None, help="cpu or cuda (default: cuda if available)")
    p.add_argument("--from-scratch", action="store_true",
                   help="run the whole model for every view count (no backbone-feature reuse; for checking)")
    p.add_argument("--per-object", action="store_true",
                   help="also store every object's scores in the JSON and in FILE.per_object.csv.gz")
    p.add_argument("--baseline", action="store_true", help="score the trivial baselines instead of a checkpoint")
    p.set_defaults(func=run)


def run(args) -> int:
    import json
    import math
    import sys
    from pathlib import Path

    from lego.base.errors import UsageError
    from lego.commands.preflight import check_device, dataset_inputs, not_an_input, writable_file

    # before any work: an hour of evaluation must not end in "cannot write --out"
    writable_file(args.out, suffix=".json", what="the .csv and .md go next to it")
    out = Path(args.out)
    outputs = [out, out.with_suffix(".md")] + ([] if args.baseline else [out.with_suffix(".csv")])
    if args.per_object and not args.baseline:
        outputs.append(per_object_path(out))
    not_an_input(outputs, dataset_inputs(args.data) + ([Path(args.ckpt)] if args.ckpt and not args.baseline else []))
    check_device(args.device)
    if args.threshold is not None and not 0 < args.threshold < 1:
        raise UsageError(f"--threshold {args.threshold}: expected a value in (0, 1)")
    if args.batch_size is not None and args.batch_size < 1:
        raise UsageError(f"--batch-size {args.batch_size}: expected a positive number of objects per batch")
    if args.max_objects is not None and args.max_objects < 1:
        raise UsageError(f"--max-objects {args.max_objects}: expected a positive count")
    if args.baseline:
        return _run_baselines(args)
    if not args.ckpt:
        raise UsageError("--ckpt: required (a model.pt or .ckpt from `train`), unless --baseline is given")
    from lego.base import atomic
    from lego.base.views import DEFAULT_VIEWS, parse_views
    from lego.compute.fingerprint import data_fingerprint
    from lego.data.layout import check_data_root
    from lego.engine.checkpoint import checkpoint_info, load_model
    from lego.engine.evaluate import evaluate, undefined_warning, write_results
    from lego.experiments.measure import per_object_csv

    preset, overrides = expected_config_from_args(args)
    model, cfg = load_model(args.ckpt, preset, overrides=overrides)
    check_data_root(args.data)
    views = parse_views(args.views) if args.views else (list(DEFAULT_VIEWS) if cfg.variant == "m" else [1])
    info = checkpoint_info(args.ckpt)
    meta = {"checkpoint": str(args.ckpt), "preset": info.get("preset"), "git_commit": info.get("git_commit"),
            "global_step": info.get("global_step"), "data_fingerprint": data_fingerprint(args.data)}
    results = evaluate(model, cfg, args.data, views, split=args.split, max_objects=args.max_objects,
                       reuse_features=not args.from_scratch, with_fscore=not args.no_fscore,
                       threshold=args.threshold, batch_size=args.batch_size, device=args.device, progress=True,
                       per_object=args.per_object, meta=meta)
    paths = write_results(results, args.out, title=f"{args.ckpt} on {args.data} ({args.split})")
    if args.per_object:
        paths["per_object"] = atomic.write_bytes(per_object_path(out), per_object_csv(results["per_object"]))
    warning = undefined_warning(results)
    if warning:
        print(f"python -m lego eval: warning: {warning}", file=sys.stderr)
    summary = {k: {m: (round(v, 4) if isinstance(v, float) and math.isfinite(v) else None)
                   for m, v in o.items() if m != "n"} for k, o in results["overall"].items()}
    print(json.dumps({"overall": summary, **{k: str(p) for k, p in paths.items()}}))
    return 0


def per_object_path(out):
    """FILE.json -> FILE.per_object.csv.gz beside it."""
    return out.with_suffix(".per_object.csv.gz")


def _run_baselines(args) -> int:
    import json
    import sys
    from pathlib import Path

    from lego.base.atomic import write_text
    from lego.base.errors import UsageError
    from lego.data.layout import check_data_root, check_split_lists
    from lego.engine.evaluate import json_safe, undefined_warning
    from lego.jobs.baselines import baselines_markdown, evaluate_baselines

    out = Path(args.out)
    if out.suffix.lower() != ".json":
        raise UsageError(f"--out {out}: expected a .json file name (the .md goes next to it)")
    check_data_root(args.data)
    check_split_lists(args.data)  # the baselines are fit on train: a test object listed there too would leak
    results = evaluate_baselines(args.data, split=args.split, tau=0.3 if args.threshold is None else args.threshold,
                                 max_objects=args.max_objects, with_fscore=not args.no_fscore)
    warning = undefined_warning(results)
    if warning:
        print(f"python -m lego eval: warning: {warning}", file=sys.stderr)
    write_text(out, json.dumps(json_safe(results), indent=2, allow_nan=False) + "\n")
    write_text(out.with_suffix(".md"), baselines_markdown(results))
    print(json.dumps({name: {rule: {"threshold": r["threshold"], "iou": round(r["overall"]["all"]["iou"], 4)}
                             for rule, r in rules.items()} for name, rules in results["baselines"].items()}))
    return 0
