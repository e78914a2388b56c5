"""`python -m lego data synth | check | silhouette-check`: make, check and inspect datasets in the 3D-R2N2 layout."""

from __future__ import annotations


def register(sub) -> None:
    p = sub.add_parser("data", help="make, check and inspect datasets in the 3D-R2N2 layout")
    dsub = p.add_subparsers(dest="data_command", required=True, metavar="DATA_COMMAND")

    s = dsub.add_parser("synth", help="generate a synthetic ShapeNet-like dataset in the exact 3D-R2N2 format")
    s.add_argument("--out", required=True, help="dataset root to create")
    s.add_argument("--preset", default="tiny", help="dataset size preset (tiny, small, ...)")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    s.add_argument("--objects-per-category", type=int, default=None, help="override the preset's count")
    s.add_argument("--excerpt", metavar="SPLIT:K", default=None,
                   help="only the first K objects of SPLIT per category (byte-identical to the full dataset's) and "
                        "the training split's voxels, e.g. test:8 (what tutorial 1 evaluates)")
    s.add_argument("--confirmation", action="store_true",
                   help="the confirmation test set: every test object of the preset's dataset drawn with the "
                        "confirmation seed (lego.data.synth.CONFIRMATION_SEED), and its training voxels; evaluation only")
    s.set_defaults(func=run_synth)

    c = dsub.add_parser("check", help="scan a dataset and report every problem (exit 1 if any)")
    _add_root(c)
    c.set_defaults(func=run_check)

    sc = dsub.add_parser("silhouette-check",
                         help="IoU of each object's projected voxels against its renderings' alpha masks")
    _add_root(sc)
    sc.set_defaults(func=run_silhouette_check)


def _add_root(p) -> None:
    """The dataset root, positional; `--data ROOT` (what train, eval and sweep take) is answered with one line saying
    so, not the top-level usage and "unrecognized arguments: --data"."""
    import argparse

    p.add_argument("root", nargs="?", default=None, help="the dataset root (3D-R2N2 layout)")
    p.add_argument("--data", dest="data_option", default=None, help=argparse.SUPPRESS)


def _root(args) -> None:
    from lego.base.errors import UsageError

    command = f"python -m lego data {args.data_command}"
    if args.data_option is not None:
        raise UsageError(f"--data {args.data_option}: the dataset root is positional here; expected "
                         f"`{command} {args.root or args.data_option}`")
    if args.root is None:
        raise UsageError(f"the dataset root is missing; expected `{command} ROOT`")


def run_synth(args) -> int:
    """`python -m lego data synth --out DIR --preset NAME --seed S [--workers K] [--objects-per-category N]`."""
    import json
    import time

    from lego.base.errors import UsageError
    from lego.commands.preflight import writable_folder
    from lego.data import taxonomy
    from lego.data.synth import PRESETS, generate, is_current

    writable_folder(args.out)  # before generating anything
    if args.objects_per_category is not None:
        n = args.objects_per_category
    elif args.preset in PRESETS:
        n = PRESETS[args.preset]
    else:
        raise UsageError(f"--preset {args.preset!r}: unknown dataset preset, expected one of {', '.join(PRESETS)}")
    if args.workers is not None and args.workers < 1:
        raise UsageError(f"--workers {args.workers}: expected at least 1")
    total = n * len(taxonomy.CATEGORIES)
    if args.confirmation:
        from lego.data.synth import CONFIRMATION_SEED, confirmation_excerpt

        if args.excerpt is not None or args.seed != 0:
            raise UsageError(f"--confirmation: it sets the seed ({CONFIRMATION_SEED}) and the excerpt (the whole test "
                             "split) itself; expected no --seed or --excerpt beside it")
        start = time.perf_counter()
        root = confirmation_excerpt(args.out, n, workers=args.workers)
        tests = sum(len(e["test"]) for e in json.loads((root / taxonomy.TAXONOMY_FILE).read_text()))
        print(f"{root}: the confirmation test set, {tests} test objects of the {total}-object dataset drawn with "
              f"seed {CONFIRMATION_SEED}, and its training voxels, in {time.perf_counter() - start:.1f} s")
        return 0
    if args.excerpt is not None:
        from lego.data.synth import generate_excerpt

        split, _, k = args.excerpt.partition(":")
        if not k.isdigit() or int(k) < 1:
            raise UsageError(f"--excerpt {args.excerpt!r}: expected SPLIT:K with K a positive count, e.g. test:8")
        start = time.perf_counter()
        root = generate_excerpt(args.out, n, args.seed, split=split, per_category=int(k), workers=args.workers)
        print(f"{root}: the first {k} {split} objects per category of the {total}-object dataset (seed {args.seed}) "
              f"and its training voxels, in {time.perf_counter() - start:.1f} s")
        return 0
    if is_current(args.out, n, args.seed):
        print(f"{args.out}: already holds these {total} objects ({n} per category, seed {args.seed}); nothing to do")
        return 0
    start = time.perf_counter()
    root = generate(args.out, n, args.seed, args.workers)
    print(f"{root}: {total} objects ({n} per category, seed {args.seed}) in {time.perf_counter() - start:.1f} s")
    return 0


def run_check(args) -> int:
    from lego.data.check import run

    _root(args)
    return run(args)


def run_silhouette_check(args) -> int:
    from lego.data.silhouette import run

    _root(args)
    return run(args)
