"""`python -m lego train --preset NAME --data DIR --out RUN_DIR [--set key=value ...] [--resume | --overwrite]`.

Writes RUN_DIR/{config.json, metrics.csv, checkpoints/last.ckpt, model.pt} (see lego.engine.train). A folder that
already holds a run is refused unless --resume continues it or --overwrite replaces it (its run files are
removed first, so nothing is appended to the old metrics.csv). Ctrl-C (SIGINT) or SIGTERM (kill, SLURM's time
limit, preemption, scancel) stops after the current batch with one line naming the step, the last checkpoint
and the command that resumes from it, exit status 130 (SIGINT) or 143 (SIGTERM); the final model.pt is not
written.
"""

from __future__ import annotations


def register(sub) -> None:
    from lego.commands.cli import add_config_args

    p = sub.add_parser("train", help="train LegoFormer on a dataset in the 3D-R2N2 layout")
    add_config_args(p)
    p.add_argument("--data", required=True, metavar="DIR", help="dataset root (ShapeNet.json, ShapeNetRendering/, ShapeNetVox32/)")
    p.add_argument("--out", required=True, metavar="RUN_DIR", help="run folder to create (or continue with --resume)")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--resume", action="store_true", help="continue from RUN_DIR/checkpoints/last.ckpt")
    mode.add_argument("--overwrite", action="store_true",
                      help="replace the run RUN_DIR holds (its model.pt, config.json, metrics.csv, checkpoints/)")
    p.add_argument("--no-progress", action="store_true",
                   help="no progress output (where stderr is not a terminal, progress is a line every 10%%)")
    p.set_defaults(func=run)


def resume_command(args) -> str:
    """The command line that continues this run (the same config, plus --resume)."""
    import shlex

    argv = ["python", "-m", "lego", "train", "--preset", str(args.preset), "--data", str(args.data),
            "--out", str(args.out)]
    for item in args.overrides:
        argv += ["--set", item]
    if args.no_progress:
        argv.append("--no-progress")
    return shlex.join(argv + ["--resume"])


def interrupted_message(args, cfg, stop) -> str:
    """What a stopped `train` says, in one line: the signal, the step it stopped at, the last checkpoint (and
    its step) and the command that resumes from it. `stop` is the `lego.base.errors.Interrupted` that fit raised."""
    import signal

    if not stop.changed:
        return str(stop)
    name = signal.Signals(stop.signum).name
    where = f" at step {stop.step}" if stop.step is not None else " before the first step"
    if stop.checkpoint is None:
        again = resume_command(args).replace(" --resume", " --overwrite")
        return (f"interrupted by {name}{where}, before the first checkpoint (written every val_every_steps="
                f"{cfg.val_every_steps} steps): nothing to resume; start again with: {again}")
    step = f" (step {stop.checkpoint_step})" if stop.checkpoint_step is not None else ""
    return f"interrupted by {name}{where}; the last checkpoint is {stop.checkpoint}{step}; resume with: {resume_command(args)}"


def run(args) -> int:
    import json

    from lego.base.errors import Interrupted
    from lego.base.progress import is_terminal
    from lego.commands.cli import config_from_args
    from lego.commands.preflight import writable_folder

    cfg = config_from_args(args)
    writable_folder(args.out)
    from lego.engine.stem import fit_with_stem

    # SIGINT (Ctrl-C) and SIGTERM (kill, SLURM) stop training after the current batch and make fit raise
    # Interrupted (lego.engine.stops); the command adds the exact command line that resumes
    try:
        path = fit_with_stem(cfg, args.data, args.out, resume=args.resume, overwrite=args.overwrite, preset=args.preset,
                   progress=not args.no_progress, model_summary=not args.no_progress and is_terminal())
    except Interrupted as stop:
        raise Interrupted(interrupted_message(args, cfg, stop), signum=stop.signum, step=stop.step,
                          checkpoint=stop.checkpoint, checkpoint_step=stop.checkpoint_step,
                          changed=stop.changed) from None
    from pytorch_lightning.utilities import rank_zero_only

    if rank_zero_only.rank == 0:  # under DDP every rank runs this command: one summary line
        print(json.dumps({"model": str(path), "run_dir": str(args.out)}))
    return 0
