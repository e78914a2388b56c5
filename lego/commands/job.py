"""`python -m lego job KIND ...`: one job of the main job's workflow (workflow/rules/*.smk run these).

    python -m lego job stem KEY       --experiment FILE   pretrain one stem
    python -m lego job model KEY      --experiment FILE   train and evaluate one model
    python -m lego job baselines      --experiment FILE   the trivial baselines
    python -m lego job report ABL/RUN --experiment FILE   execute one ablation notebook (loads its model)
    python -m lego job confirm ABL/RUN --experiment FILE  score the run's model on the confirmation test set
    python -m lego job tutorial NAME --out DIR            execute one tutorial

FILE is the experiment file the workflow validated (config/config.yaml with the sweep's settings written onto it);
the job rebuilds the same `lego.experiments.plan.Plan` from it and looks its work up there. The sweep's settings
can also be given as options (`--preset tiny --seeds 2`: the same options as `lego sweep`, from the schema).
"""

from __future__ import annotations

import argparse
import os
from typing import Any

from lego.base import processes
from lego.base.paths import project_path
from lego.base.presets import parse_overrides
from lego.experiments import experiment_file
from lego.experiments import tasks as jobs
from lego.experiments.plan import Plan, Settings
from lego.jobs.model_cache import default_data_dir

_TYPES = {"integer": int, "string": str}


def _option(name: str) -> str:
    return "--" + name.replace("_", "-")


def _kind(prop: dict[str, Any]) -> str:
    """A setting's JSON type as an option reads it: "array" (a comma-separated list), "integer", "object"
    (`--set key=value`, repeated) or "string"."""
    kinds = prop.get("type")
    kinds = kinds if isinstance(kinds, list) else [kinds]
    return next((k for k in ("array", "integer", "object") if k in kinds), "string")



def add_plan_args(p: argparse.ArgumentParser) -> None:
    """--experiment FILE and one option per setting of the experiment file's schema (its type, description and
    default: the file's own value when the option is not given)."""
    p.add_argument("--experiment", "--configfile", dest="experiment", default=None, metavar="FILE",
                   help=f"the experiment file (default {experiment_file.CONFIG_FILE}, or ${experiment_file.ENV_VAR})")
    for name, prop in experiment_file.setting_properties().items():
        kind = _kind(prop)
        if kind == "object":  # `set`: --set key=value, repeated
            p.add_argument(_option(name), dest=name, action="append", default=None, metavar="KEY=VALUE",
                           help=f"{prop.get('description', '')} (over the experiment file's)")
            continue
        metavar = "N" if kind == "integer" else ("A,B,..." if kind == "array" else name.upper())
        p.add_argument(_option(name), dest=name, default=None, type=_TYPES.get(kind, str), metavar=metavar,
                       help=f"{prop.get('description', '')} (default: the experiment file's)")


def settings_from_args(args: argparse.Namespace):
    """The sweep's settings: the experiment file with the options given written onto it, validated."""
    overrides: dict[str, Any] = {}
    for name, prop in experiment_file.setting_properties().items():
        value = getattr(args, name, None)
        if value is None:
            continue
        if _kind(prop) == "array":
            value = list(dict.fromkeys(s.strip() for s in str(value).split(",") if s.strip()))  # each once
        if _kind(prop) == "object":  # --set key=value ...: typed by the config field, over the file's `set:`
            value = parse_overrides(value)
        overrides[name] = value
    if overrides.get("preset") and "data" not in overrides and getattr(args, "experiment", None) is None:
        overrides["data"] = default_data_dir(overrides["preset"])  # --preset tiny: data/synthetic-tiny
    if "set" in overrides:
        config = experiment_file.load(args.experiment)
        overrides["set"] = {**(config.get("set") or {}), **overrides["set"]}
    config = experiment_file.load(args.experiment, **overrides)
    return Settings.from_config(config)


def register(sub) -> None:
    p = sub.add_parser("job", help="run one job of the main job's workflow (workflow/Snakefile calls these)")
    kinds = p.add_subparsers(dest="kind", required=True, metavar="KIND")
    for kind, target, helptext in (("stem", "KEY", "pretrain one stem"), ("model", "KEY", "train and evaluate one model"),
                                   ("report", "ABLATION/RUN-ID", "execute one ablation notebook"),
                                   ("confirm", "ABLATION/RUN-ID", "score one run's model on the confirmation test set"),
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
    processes.stop_with_sweep()  # a job of a local sweep ends with it, even when the sweep is killed
    if args.kind == "tutorial":
        print(jobs.tutorial(args.target, args.out))
        return 0
    if args.experiment:  # the report's notebook kernel reads the same ablations (an entry of the user's own, too)
        os.environ[experiment_file.ENV_VAR] = str(project_path(args.experiment))
    plan = Plan.build(settings_from_args(args))
    if args.kind == "stem":
        print(jobs.stem(plan, args.target))
    elif args.kind == "model":
        print(jobs.model(plan, args.target))
    elif args.kind == "baselines":
        print(jobs.baselines(plan))
    elif args.kind == "confirm":
        done = jobs.confirm(plan, args.target)
        print(f"{args.target}: scored on the confirmation set's {done['n_objects']} test objects"
              + (" (already)" if done.get("skipped") else ""))
    else:
        print(jobs.report(plan, args.target))
    return 0
