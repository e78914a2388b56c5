"""`python -m lego sweep` (the main job on its engine), `collect` (tables), `tutorials` (executed copies).

    python -m lego sweep [--experiment FILE] [--preset small] [--only query_count,train_views] [--seeds N]
                         [--cores K] [--executor local|slurm] [--slurm-partition P] [--slurm-gpu-partition G] [--slurm-account A]
                         [--slurm-node-grace SECONDS] [--tutorials DIR] [--data DIR] [--results DIR]
                         [--dry-run] [-- SNAKEMAKE-ARGS...]

Every setting option writes onto the experiment file (config/config.yaml, or --experiment FILE merged over it);
the options are generated from its schema (workflow/schemas/config.schema.yaml).
    python -m lego collect [--results DIR] [--preset NAME] [--only ABLATION,...]
    python -m lego tutorials [--out results/tutorials] [--only 01,04]

`sweep` is a thin front of Snakemake (workflow/Snakefile, `lego.commands.workflow`): anything after `--` goes to
Snakemake as it is (e.g. `-- --forcerun model` or `-- --dag`).
"""

from __future__ import annotations

from lego.base.errors import UsageError
from lego.base.paths import project_path
from lego.commands import workflow
from lego.commands.job import add_plan_args, settings_from_args
from lego.compute.fingerprint import data_fingerprint
from lego.experiments import experiment_file
from lego.experiments.plan import Plan, check_confirmation, default_results, synthetic_seed, synthetic_size


def _only(text: str | None) -> list[str] | None:
    return [s.strip() for s in text.split(",") if s.strip()] if text else None


def register(sub) -> None:
    p = sub.add_parser("sweep", help="run the ablation sweep as a Snakemake workflow (dataset, stem, models, "
                                     "notebooks, tables), locally or on SLURM")
    add_plan_args(p)
    p.add_argument("--cores", type=int, default=None, metavar="K",
                   help="local executor: cores Snakemake may use (default all); each training uses one")
    p.add_argument("--executor", default="local", choices=workflow.EXECUTORS,
                   help="local (this machine) or slurm (sbatch, profile workflow/profiles/slurm)")
    p.add_argument("--slurm-partition", default=None, metavar="NAME",
                   help="slurm executor: the partition of every job that uses no GPU, and of the trainings too unless "
                        "--slurm-gpu-partition says otherwise (default $LEGO_SLURM_PARTITION, else SLURM's)")
    p.add_argument("--slurm-gpu-partition", default=None, metavar="NAME",
                   help="slurm executor: the partition of the trainings of a GPU preset (paper-m, paper-s); the "
                        "reports, tables, baselines and scorings stay on --slurm-partition "
                        "(default $LEGO_SLURM_GPU_PARTITION, else --slurm-partition)")
    p.add_argument("--slurm-account", default=None, metavar="NAME",
                   help="slurm executor: the account of every job (default $LEGO_SLURM_ACCOUNT)")
    p.add_argument("--slurm-node-grace", type=float, default=workflow.NODE_GRACE_S, metavar="SECONDS",
                   help="slurm executor: how long a down, drained or not-responding node may hold this sweep's jobs "
                        "up before the sweep says so, in one line (it keeps waiting; Ctrl-C cancels its jobs) "
                        f"(default {workflow.NODE_GRACE_S:.0f})")
    p.add_argument("--dry-run", action="store_true", help="list the runs, their state and Snakemake's jobs; run nothing")
    p.add_argument("--since", type=float, default=None, metavar="EPOCH",
                   help="count the run record's total wall time from this Unix time (`make tables` passes its start)")
    p.add_argument("--collect-only", action="store_true", help="only rebuild the tables from the run folders")
    p.add_argument("snakemake_args", nargs="*", metavar="-- SNAKEMAKE-ARGS",
                   help="passed on to Snakemake (after `--`)")
    p.set_defaults(func=run_sweep)

    t = sub.add_parser("tutorials", help="execute the tutorial notebooks at their defaults into results/tutorials "
                                         "(.ipynb and .html), one after the other")
    t.add_argument("--out", default="results/tutorials", metavar="DIR")
    t.add_argument("--only", metavar="PREFIX[,...]", help="e.g. 01,04 (default: every notebooks/0*.ipynb)")
    t.set_defaults(func=run_tutorials)

    c = sub.add_parser("collect", help="build results/<ablation>.csv/.md/.tex and figures from the run folders")
    c.add_argument("--results", default="results", metavar="DIR")
    c.add_argument("--preset", default=None, metavar="NAME", help="use the runs of this preset (needed if several)")
    c.add_argument("--only", metavar="ABLATION[,...]")
    c.add_argument("--experiment", default=None, metavar="FILE",
                   help="the experiment file whose ablations to collect (default config/config.yaml)")
    c.set_defaults(func=run_collect)


def run_tutorials(args) -> int:
    from lego.base.errors import LegoError
    from lego.experiments import tasks as jobs
    from lego.experiments.plan import tutorial_notebooks

    failed = []
    for source in tutorial_notebooks(_only(args.only)):
        try:
            print(f"ok      {jobs.tutorial(source.stem, args.out)}")
        except LegoError as err:
            print(f"FAILED  {err}")
            failed.append(source.stem)
    return 1 if failed else 0


def run_collect(args) -> int:
    from lego.experiments.collect import collect  # matplotlib, pandas: only when collecting

    if not project_path(args.results).is_dir():
        raise UsageError(f"--results {args.results}: no such folder (expected the folder of a sweep's run folders)")
    experiment_file.check_results_owner(args.results, getattr(args, "experiment", None))
    if getattr(args, "experiment", None):
        from lego.experiments import ablations

        ablations.use(experiment_file.load(args.experiment))
    written = collect(args.results, preset=args.preset, only=_only(args.only))
    for name, paths in written.items():
        print(f"{name}: " + ", ".join(str(p) for p in paths.values()))
    return 0


def run_sweep(args) -> int:
    settings = settings_from_args(args)
    experiment_file.check_results_owner(settings.results, args.experiment)
    if args.collect_only:
        args.results = settings.results
        return run_collect(args)
    if args.cores is not None and args.cores < 1:
        raise UsageError(f"--cores {args.cores}: expected at least 1")
    if not args.slurm_node_grace >= 0:
        raise UsageError(f"--slurm-node-grace {args.slurm_node_grace:g}: expected a number of seconds, at least 0")
    if project_path(settings.results).exists() and not project_path(settings.results).is_dir():
        raise UsageError(f"--results {settings.results}: is a file (expected a folder for the run folders)")
    if project_path(settings.data).exists() or not synthetic_size(settings.data):
        data_fingerprint(settings.data)  # a one-line DataError unless it is a dataset (a synthetic one is made)
    check_confirmation(settings)  # the same for a confirmation set of the user's
    check_pretrained_backbone(settings)
    if args.dry_run:
        if project_path(settings.data).exists():
            print("\n".join(workflow.status_lines(Plan.build(settings))))
        else:  # the dataset is made first; what the committed runs were made by is known without it
            print("\n".join(workflow.committed_lines(settings)))
    code = workflow.run(settings, cores=args.cores, executor=args.executor, dry_run=args.dry_run, since=args.since,
                        extra=args.snakemake_args, slurm_partition=args.slurm_partition,
                        slurm_gpu_partition=args.slurm_gpu_partition,
                        slurm_account=args.slurm_account, slurm_node_grace=args.slurm_node_grace)
    hint = pooling_hint(settings)
    if code == 0 and not args.dry_run and hint:
        print(hint)
    return code


def check_pretrained_backbone(settings) -> None:
    """A paper-preset sweep trains on the ImageNet VGG16 (`lego.experiments.plan.paper_defaults`); where its weights
    are not in the torch hub cache it is refused before anything runs, in one line saying where to put them (a sweep
    downloads nothing)."""
    from lego.base.errors import DataError
    from lego.experiments.ablations import SWEEP_SET
    from lego.experiments.plan import paper_defaults, variant_preset

    presets = {variant_preset(settings.preset, v) for v in ("m", "s")}
    if not any({**paper_defaults(p), **SWEEP_SET}.get("pretrained_backbone") for p in presets):
        return
    from lego.model.backbone import vgg16_weights_location  # torch: only for a paper preset

    url, path = vgg16_weights_location()
    if not path.is_file():
        raise DataError(f"preset {settings.preset}: the paper's ImageNet VGG16 weights are not at {path} (the torch "
                        f"hub cache; TORCH_HOME moves it); expected that file, from {url}, or `--set "
                        "pretrained_backbone=false` for a random frozen VGG16")


def pooling_hint(settings) -> str | None:
    """For a sweep on another draw of the training data (data/synthetic-SIZE-drawN): the command that pools it with the
    first draw's runs in that results folder's confirmation.md (`lego.experiments.draws`); None for any other sweep."""
    from lego.data.synth import DEVELOPMENT_SEED

    size = synthetic_size(settings.data)
    if not size or synthetic_seed(settings.data) == DEVELOPMENT_SEED:
        return None
    first = default_results(settings.preset, f"data/synthetic-{size}")
    return (f"another draw of the training data: `python -m lego collect --results {first} --preset {settings.preset}` "
            f"pools it with the other draws under {first}/ in {first}/confirmation.md")
