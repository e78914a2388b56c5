"""`python -m lego confirm --data data/synthetic-small-confirm [--results results] [--models runs/models]`: every finished
run's model scored on the confirmation test set, evaluation only (`lego.experiments.confirmation`), then the
discussions on it (`lego.experiments.discussion` with evaluation="confirmation") written to
RESULTS/confirmation.md.
"""

from __future__ import annotations


def register(sub) -> None:
    p = sub.add_parser("confirm", help="score every finished run's model on the confirmation test set (evaluation only)")
    p.add_argument("--data", required=True, metavar="DIR",
                   help="the confirmation test set (`data synth --confirmation`), or any dataset in the 3D-R2N2 layout")
    p.add_argument("--results", default="results", help="the results folder whose run folders are scored (default results)")
    p.add_argument("--models", default="runs/models", help="the trained-model cache the runs' models are in")
    p.add_argument("--only", default=None, metavar="ABLATION[,...]", help="only these ablations (default all)")
    p.add_argument("--preset", default=None, help="the runs' preset, when folders of several presets exist")
    p.add_argument("--device", default="cpu", help="cpu or cuda (default cpu)")
    p.set_defaults(func=run)


def run(args) -> int:
    from lego.base.errors import UsageError
    from lego.base.paths import project_path
    from lego.commands.preflight import check_device
    from lego.data.layout import check_data_root, check_split_lists
    from lego.experiments import collect, confirmation, discussion

    check_device(args.device)
    check_data_root(args.data)
    check_split_lists(args.data)
    only = None if args.only is None else [n.strip() for n in args.only.split(",") if n.strip()]
    folders = confirmation.run_folders(args.results, only)
    if not folders:
        raise UsageError(f"--results {args.results}: no finished run folders (<ablation>/<run>/metrics.json)"
                         f"{' of ' + ', '.join(only) if only else ''}; expected the results of a sweep")
    for i, folder in enumerate(folders, 1):
        done = confirmation.evaluate_run(folder, args.data, args.models, device=args.device)
        print(f"[{i}/{len(folders)}] {folder.parent.name}/{folder.name}: "
              f"{'already scored' if done.get('skipped') else 'scored'} on {done['n_objects']} objects")
    results = project_path(args.results)
    paper = collect.load_paper(collect.PAPER_DIR)
    names = sorted({f.parent.name for f in folders}, key=list(discussion.ABLATIONS).index)
    tables = [collect.build_table(n, results, paper, args.preset) for n in names]
    path = collect.write_confirmation(results, tables, f"`python -m lego confirm --data {args.data}` from "
                                      f"`{args.results}/<ablation>/<run>/{confirmation.FOLDER}/`")
    print(path)
    return 0
