"""`python -m lego sweep` (run the ablation notebooks over their grids), `collect` (tables), `tutorials` (executed copies).

    python -m lego sweep --preset small [--only query_count,train_views] [--seeds N] [--workers K]
                         [--data DIR] [--results DIR] [--models DIR] [--dry-run] [--collect-only]
    python -m lego collect [--results DIR] [--preset NAME] [--only ABLATION,...]
    python -m lego tutorials [--out results/tutorials] [--only 01,04]
"""

from __future__ import annotations


def _only(text: str | None) -> list[str] | None:
    return [s.strip() for s in text.split(",") if s.strip()] if text else None


def register(sub) -> None:
    from lego.ablations import ABLATIONS, EVAL_VIEWS

    p = sub.add_parser("sweep", help="execute the ablation notebooks over their grids with papermill, then collect "
                                     "the tables")
    p.add_argument("--preset", required=True, metavar="NAME", help="config preset of every run (tiny, small, paper-m, ...)")
    p.add_argument("--only", metavar="ABLATION[,...]", help=f"ablations to run (default all: {', '.join(ABLATIONS)})")
    p.add_argument("--seeds", type=int, default=1, metavar="N", help="seeds 0..N-1 per setting (default 1)")
    p.add_argument("--workers", type=int, default=1, metavar="K", help="runs executed in parallel (default 1); "
                   "each gets cores/K threads")
    p.add_argument("--threads", type=int, default=None, metavar="N",
                   help="torch threads per run (default cores/K; 1 is often fastest for small models on a busy CPU)")
    p.add_argument("--data", metavar="DIR", help="dataset root (default data/synthetic-small or -tiny for those presets)")
    p.add_argument("--results", default="results", metavar="DIR", help="where run folders and tables go (default results)")
    p.add_argument("--models", default="runs/models", metavar="DIR",
                   help="shared trained-model cache (default runs/models)")
    p.add_argument("--eval-views", default=EVAL_VIEWS, metavar="K,K,...", help=f"evaluation view counts ({EVAL_VIEWS})")
    p.add_argument("--max-steps", type=int, default=-1, metavar="N",
                   help="bound every training to N steps (default: the preset's max_steps)")
    p.add_argument("--timeout", type=float, default=None, metavar="S", help="stop a run after S seconds (default none)")
    p.add_argument("--no-retry-failed", dest="retry_failed", action="store_false",
                   help="leave runs that failed earlier as they are (default: run them again)")
    p.add_argument("--dry-run", action="store_true", help="list the runs, their state and the models to train; run nothing")
    p.add_argument("--since", type=float, default=None, metavar="EPOCH",
                   help="count the run record's total wall time from this Unix time (`make tables` passes its start)")
    p.add_argument("--collect-only", action="store_true", help="only rebuild the tables from the run folders")
    p.add_argument("--no-collect", dest="collect", action="store_false", help="do not build the tables afterwards")
    p.add_argument("--tutorials", default=None, metavar="DIR",
                   help="also execute the tutorials at their defaults into DIR, in the same workers whenever no run "
                        "can start (see `tutorials`)")
    p.set_defaults(func=run_sweep)

    t = sub.add_parser("tutorials", help="execute the tutorial notebooks at their defaults into results/tutorials "
                                         "(.ipynb and .html)")
    t.add_argument("--out", default="results/tutorials", metavar="DIR")
    t.add_argument("--only", metavar="PREFIX[,...]", help="e.g. 01,04 (default: every notebooks/0*.ipynb)")
    t.add_argument("--timeout", type=float, default=None, metavar="S", help="stop a tutorial after S seconds")
    t.add_argument("--workers", type=int, default=1, metavar="K", help="tutorials at a time (one thread each)")
    t.set_defaults(func=run_tutorials)

    c = sub.add_parser("collect", help="build results/<ablation>.csv/.md/.tex and figures from the run folders")
    c.add_argument("--results", default="results", metavar="DIR")
    c.add_argument("--preset", default=None, metavar="NAME", help="use the runs of this preset (needed if several)")
    c.add_argument("--only", metavar="ABLATION[,...]")
    c.set_defaults(func=run_collect)


def run_tutorials(args) -> int:
    from lego.sweep import execute_tutorials

    summary = execute_tutorials(args.out, only=_only(args.only), timeout=args.timeout, workers=args.workers)
    print(f"tutorials: {len(summary['ok'])} ok, {len(summary['failed'])} failed; {args.out}")
    return 1 if summary["failed"] else 0


def run_collect(args) -> int:
    from lego.collect import collect

    written = collect(args.results, preset=args.preset, only=_only(args.only))
    for name, paths in written.items():
        print(f"{name}: " + ", ".join(str(p) for p in paths.values()))
    return 0


def run_sweep(args) -> int:
    import time

    from lego import sweep
    from lego.errors import UsageError
    from lego.fingerprint import data_fingerprint
    from lego.model_cache import default_data_dir
    from lego.paths import project_path

    only = _only(args.only)
    if args.collect_only:
        return run_collect(args)
    if args.workers < 1:
        raise UsageError(f"--workers {args.workers}: expected at least 1")
    data = args.data or default_data_dir(args.preset)
    data_fingerprint(data)  # a one-line DataError if it is not a dataset
    runs = sweep.plan(args.preset, data, args.results, only=only, seeds=args.seeds, eval_views=args.eval_views,
                      max_steps=args.max_steps, model_cache=args.models)
    if args.dry_run:
        keys = {}
        for r in runs:
            state = sweep.run_status(r)
            cached = project_path(args.models) / str(r.model_key) / "cache.json"
            keys.setdefault(r.model_key, cached.is_file())
            print(f"{state:8s} {r.name:50s} model {r.model_key}")
        todo = sum(not v for v in keys.values())
        print(f"{len(runs)} runs, {len(keys)} distinct models ({todo} to train)")
        return 0
    t0 = time.perf_counter()
    stems = sweep.prepare_stems(runs, data, preset=args.preset)
    # the tutorials take a worker whenever no run can start: they fill the sweep's end
    tutorials = sweep.tutorial_jobs(args.tutorials) if args.tutorials else []
    summary = sweep.run_sweep(runs, workers=args.workers, retry_failed=args.retry_failed, timeout=args.timeout,
                               threads=args.threads, fillers=tutorials)
    record = sweep.run_record(runs, summary, preset=args.preset, seeds=args.seeds, workers=args.workers, data_dir=data)
    record["stems"] = stems
    if args.collect:
        from lego.collect import collect

        collect(args.results, preset=args.preset, only=only)
    failed_tutorials = []
    if args.tutorials:
        tut = sweep.tutorial_summary(summary.pop("fillers"), args.tutorials)
        record["tutorials"] = tut
        failed_tutorials = tut["failed"]
    record["wall_seconds_total"] = round(time.perf_counter() - t0, 1)
    if args.since is not None:  # the whole job, dataset generation included
        record["wall_seconds_total"] = round(time.time() - args.since, 1)
        record["wall_seconds_sweep"] = round(time.perf_counter() - t0, 1)
    path = sweep.write_run_record(record, args.results)
    print(f"sweep: {summary['ok']} ok, {summary['failed']} failed, {summary['skipped']} already done; "
          f"{record['wall_seconds_total']:.0f} s; run record {path}")
    if failed_tutorials:
        print(f"tutorials that failed: {', '.join(failed_tutorials)} (logs in {args.tutorials})")
    return 1 if summary["failed"] or failed_tutorials else 0
