"""`python -m lego train --preset NAME --data DIR --out RUN_DIR [--set key=value ...] [--resume | --overwrite]`.

Writes RUN_DIR/{config.json, metrics.csv, checkpoints/last.ckpt, model.pt} (see lego.train). A folder that
already holds a run is refused unless --resume continues it or --overwrite replaces it (its run files are
removed first, so nothing is appended to the old metrics.csv). Ctrl-C (SIGINT) stops with one line naming
the last checkpoint and the command that resumes from it, exit status 130.
"""

from __future__ import annotations


def register(sub) -> None:
    from lego.cli import add_config_args

    p = sub.add_parser("train", help="train LegoFormer on a dataset in the 3D-R2N2 layout")
    add_config_args(p)
    p.add_argument("--data", required=True, metavar="DIR", help="dataset root (ShapeNet.json, ShapeNetRendering/, ShapeNetVox32/)")
    p.add_argument("--out", required=True, metavar="RUN_DIR", help="run folder to create (or continue with --resume)")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--resume", action="store_true", help="continue from RUN_DIR/checkpoints/last.ckpt")
    mode.add_argument("--overwrite", action="store_true",
                      help="replace the run RUN_DIR holds (its model.pt, config.json, metrics.csv, checkpoints/)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (e.g. in log files)")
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


def interrupted_message(args, cfg) -> str:
    """What an interrupted `train` says: where its last checkpoint is (and its step) and how to go on."""
    from pathlib import Path

    last = Path(args.out) / "checkpoints" / "last.ckpt"
    if not last.is_file():
        again = resume_command(args).replace(" --resume", " --overwrite")
        return (f"interrupted before the first checkpoint (written every val_every_steps={cfg.val_every_steps} "
                f"steps), nothing to resume; start again with: {again}")
    step = ""
    try:
        import torch

        state = torch.load(last, map_location="cpu", weights_only=True, mmap=True)
        step = f" (step {int(state['global_step'])})"
    except Exception:  # the step is a courtesy: the resume command below reads the file properly
        pass
    return f"interrupted; the last checkpoint is {last}{step}; resume with: {resume_command(args)}"


def run(args) -> int:
    import json
    import signal

    from lego.cli import config_from_args
    from lego.commands.preflight import writable_folder
    from lego.errors import Interrupted

    cfg = config_from_args(args)
    writable_folder(args.out)
    from lego.train import fit

    # Lightning turns Ctrl-C into a silent exit(1) after its own shutdown; note the signal so that the
    # user hears what happened instead (Interrupted: one line, exit status 130).
    seen = []

    def on_sigint(signum, frame):
        seen.append(signum)
        raise KeyboardInterrupt

    previous = signal.getsignal(signal.SIGINT)
    if previous is not signal.SIG_IGN:  # started with Ctrl-C ignored (nohup, `cmd &` in a script): keep it so
        signal.signal(signal.SIGINT, on_sigint)
    try:
        path = fit(cfg, args.data, args.out, resume=args.resume, overwrite=args.overwrite, preset=args.preset,
                   progress=not args.no_progress)
    except (KeyboardInterrupt, SystemExit):
        if not seen:
            raise
        raise Interrupted(interrupted_message(args, cfg)) from None
    finally:
        signal.signal(signal.SIGINT, previous)
    from pytorch_lightning.utilities import rank_zero_only

    if rank_zero_only.rank == 0:  # under DDP every rank runs this command: one summary line
        print(json.dumps({"model": str(path), "run_dir": str(args.out)}))
    return 0
