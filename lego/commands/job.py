"""`python -m lego job KIND ...`: one job of the main job's workflow (workflow/Snakefile runs these).

    python -m lego job stem KEY       PLAN-ARGS   pretrain one stem
    python -m lego job model KEY      PLAN-ARGS   train and evaluate one model
    python -m lego job baselines      PLAN-ARGS   the trivial baselines
    python -m lego job report ABL/RUN PLAN-ARGS   execute one ablation notebook (loads its model)
    python -m lego job tutorial NAME --out DIR    execute one tutorial

PLAN-ARGS are the sweep's own (--preset, --data, --results, --models, --stems, --seeds, --only,
--eval-views, --max-steps): the job rebuilds the same `lego.experiments.plan.Plan` and looks its work up there.
"""

from __future__ import annotations

from lego.base import processes


def add_plan_args(p) -> None:
    from lego.experiments.ablations import ABLATIONS, EVAL_VIEWS

    p.add_argument("--preset", required=True, metavar="NAME", help="config preset of every run (tiny, small, paper-m, ...)")
    p.add_argument("--data", metavar="DIR", help="dataset root (default data/synthetic-small or -tiny for those presets)")
    p.add_argument("--results", default="results", metavar="DIR", help="where run folders and tables go (default results)")
    p.add_argument("--models", default="runs/models", metavar="DIR", help="trained-model cache (default runs/models)")
    p.add_argument("--stems", default="runs/stems", metavar="DIR", help="pretrained-stem cache (default runs/stems)")
    p.add_argument("--seeds", type=int, default=1, metavar="N", help="seeds 0..N-1 per setting (default 1)")
    p.add_argument("--only", metavar="ABLATION[,...]", help=f"ablations to run (default all: {', '.join(ABLATIONS)})")
    p.add_argument("--eval-views", default=EVAL_VIEWS, metavar="K,K,...", help=f"evaluation view counts ({EVAL_VIEWS})")
    p.add_argument("--max-steps", type=int, default=-1, metavar="N",
                   help="bound every training to N steps (default: the preset's max_steps)")


def settings_from_args(args):
    from lego.jobs.model_cache import default_data_dir
    from lego.experiments.plan import Settings

    only = tuple(s.strip() for s in args.only.split(",") if s.strip()) if args.only else ()
    return Settings(preset=args.preset, data=args.data or default_data_dir(args.preset), results=args.results,
                    models=args.models, stems=args.stems, seeds=args.seeds, only=only, eval_views=args.eval_views,
                    max_steps=args.max_steps, tutorials=getattr(args, "tutorials", None) or "")


def register(sub) -> None:
    p = sub.add_parser("job", help="run one job of the main job's workflow (workflow/Snakefile calls these)")
    kinds = p.add_subparsers(dest="kind", required=True, metavar="KIND")
    for kind, target, helptext in (("stem", "KEY", "pretrain one stem"), ("model", "KEY", "train and evaluate one model"),
                                   ("report", "ABLATION/RUN-ID", "execute one ablation notebook"),
                                   ("baselines", None, "the trivial baselines of the dataset")):
        k = kinds.add_parser(kind, help=helptext)
        if target:
            k.add_argument("target", metavar=target)
        add_plan_args(k)
        k.set_defaults(func=run)
    t = kinds.add_parser("tutorial", help="execute one tutorial at its defaults into OUT/<name>.ipynb and .html")
    t.add_argument("target", metavar="NAME", help="e.g. 01_quickstart")
    t.add_argument("--out", default="results/tutorials", metavar="DIR")
    t.set_defaults(func=run)


def run(args) -> int:
    from lego.experiments import tasks as jobs
    from lego.experiments.plan import Plan

    processes.stop_with_sweep()  # a job of a local sweep ends with it, even when the sweep is killed
    if args.kind == "tutorial":
        print(jobs.tutorial(args.target, args.out))
        return 0
    plan = Plan.build(settings_from_args(args))
    if args.kind == "stem":
        print(jobs.stem(plan, args.target))
    elif args.kind == "model":
        print(jobs.model(plan, args.target))
    elif args.kind == "baselines":
        print(jobs.baselines(plan))
    else:
        print(jobs.report(plan, args.target))
    return 0
