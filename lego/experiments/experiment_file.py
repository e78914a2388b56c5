"""The experiment file (config/config.yaml) and its schema (workflow/schemas/config.schema.yaml).

The schema is the one declaration of the sweep's settings and of an ablation entry: Snakemake validates the config
with it (workflow/rules/common.smk), `python -m lego sweep` validates with it and builds its options from the
settings' properties (`setting_options`), and `lego.experiments.ablations` builds its records from the entries.

    load(path=None, **overrides)  -> the validated config, every default filled in
    effective_file(config, dir)   -> a content-addressed copy the workflow's jobs read (`--experiment FILE`)
"""

from __future__ import annotations

import dataclasses
import difflib
import itertools
import json
import os
import re
import sys
from pathlib import Path
from typing import Any

# jsonschema loads its optional "iri" format checker, rfc3987_syntax (installed with jupyter-events), at import, and
# that compiles Lark grammars: 1.3 s of CPU in every job and command that reads this file
# (python-jsonschema/jsonschema#1428). Our schema declares no formats, so it is kept out of the process: without
# it jsonschema leaves the "iri" formats unchecked, as it does wherever the package is not installed.
if "jsonschema" not in sys.modules:
    sys.modules.setdefault("rfc3987_syntax", None)  # `import rfc3987_syntax` now raises ImportError

import jsonschema  # noqa: E402
import yaml  # noqa: E402

from lego.base import atomic
from lego.base.config import ABLATION_BASE, LegoConfig
from lego.base.errors import UsageError
from lego.base.paths import project_path, project_root
from lego.data.taxonomy import N_RENDERINGS

CONFIG_FILE = Path("config") / "config.yaml"
SCHEMA_FILE = Path("workflow") / "schemas" / "config.schema.yaml"
ENV_VAR = "LEGO_EXPERIMENT"  # another experiment file for every reader (tests; `lego job --experiment` sets it)
ABLATIONS_KEY = "ablations"
SWEEP_FOLDER = ".sweep"  # in a results folder: its sweeps' experiment file, logs and benchmarks (not committed)
EFFECTIVE_NAME = "experiment.json"  # a sweep's validated config, in <results>/.sweep/ (`effective_file`)


def schema() -> dict[str, Any]:
    return yaml.safe_load((project_root() / SCHEMA_FILE).read_text())


def default_path() -> Path:
    return project_path(os.environ.get(ENV_VAR) or CONFIG_FILE)


def read(path: str | os.PathLike) -> dict[str, Any]:
    """The YAML (or JSON) mapping in `path`; one line naming the file when it is not one."""
    p = project_path(path)
    try:
        data = yaml.safe_load(p.read_text())
    except OSError as err:
        raise UsageError(f"{path}: cannot read the experiment file ({err.strerror or err})") from None
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f" line {mark.line + 1}" if mark is not None else ""
        raise UsageError(f"{path}:{where} not valid YAML ({getattr(err, 'problem', None) or err})") from None
    if not isinstance(data, dict):
        raise UsageError(f"{path}: expected a mapping of settings and `ablations:`, got {type(data).__name__}")
    return data


def merge(base: dict[str, Any], update: dict[str, Any]) -> dict[str, Any]:
    """`update` over `base`, mappings merged key by key (as Snakemake merges --configfile over configfile:)."""
    out = dict(base)
    for k, v in update.items():
        out[k] = merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _fill_defaults(validator_class):
    """A validator that also writes each property's `default` into the instance (the jsonschema FAQ's recipe)."""
    validate_properties = validator_class.VALIDATORS["properties"]

    def set_defaults(validator, properties, instance, schema_):
        if isinstance(instance, dict):
            for name, sub in properties.items():
                if isinstance(sub, dict) and "default" in sub:
                    instance.setdefault(name, json.loads(json.dumps(sub["default"])))
        yield from validate_properties(validator, properties, instance, schema_)

    return jsonschema.validators.extend(validator_class, {"properties": set_defaults})


def validate(config: dict[str, Any], source: str = str(CONFIG_FILE), options: frozenset[str] = frozenset()) -> dict[str, Any]:
    """`config` checked against the schema, with its defaults filled in; one line naming the key otherwise (the
    option, `--max-steps 0`, for a setting in `options`: one given on the command line), and what it expects."""
    config = json.loads(json.dumps(config))  # a copy of plain JSON types
    full = schema()
    validator = _fill_defaults(jsonschema.Draft202012Validator)(full)
    errors = sorted(validator.iter_errors(config), key=lambda e: [str(p) for p in e.absolute_path])
    if errors:
        e = errors[0]
        path = [str(p) for p in e.absolute_path]
        where = ".".join(path) or "(top level)"
        message = f"{e.instance!r} is not allowed" if e.validator == "not" else e.message
        if e.validator == "oneOf" and isinstance(e.instance, dict):  # the message would repeat the whole entry
            keys = [k for sub in e.validator_value for k in sub.get("required", [])]
            message = f"expected exactly one of {', '.join(f'`{k}`' for k in keys)}"
        elif len(message) > 300:
            message = message[:300] + "..."
        described = full["properties"].get(path[0], {}).get("description") if len(path) == 1 else None
        if described and e.validator not in ("required", "additionalProperties"):
            message += f" (expected {described})"
        if path and path[0] in options:
            raise UsageError(f"--{path[0].replace('_', '-')} {config[path[0]]}: {message}")
        raise UsageError(f"{source}: {where}: {message}")
    for name, entry in config.get(ABLATIONS_KEY, {}).items():
        check_entry(name, entry, source)
    check_set(config.get(SET_KEY) or {}, f"--{SET_KEY} " if SET_KEY in options else f"{source}: {SET_KEY}.")
    return config


def entry_arms(entry: dict[str, Any], where: str = ABLATIONS_KEY) -> list[dict[str, Any]]:
    """An entry's arms as written: `arms:`, one per value of `values:`, or one per combination of `grid:`."""
    if "grid" in entry:
        return grid_arms(entry, where)
    return entry.get("arms") or [{"value": v} for v in entry.get("values", [])]


def grid_arms(entry: dict[str, Any], where: str = ABLATIONS_KEY) -> list[dict[str, Any]]:
    """The arms of a `grid:` entry, one per combination of its fields' values (in the order given, the last field
    fastest): value "lego-6", label "scheme=lego, n_queries=6", the fields as the arm's overrides, its run-folder
    slug from `setting` formatted with the fields (default the value)."""
    fields_ = list(entry["grid"])
    arms = []
    for combo in itertools.product(*(entry["grid"][f] for f in fields_)):
        values = dict(zip(fields_, combo))
        value = "-".join(str(v).lower() if isinstance(v, bool) else str(v) for v in combo)
        template = entry.get("setting")
        try:
            setting = template.format(value=value, **values) if template and template != "{value}" else value
        except (KeyError, IndexError, ValueError) as err:
            raise UsageError(f"{where}.setting: {template!r}: {err} is not one of the grid's fields "
                             f"({', '.join(fields_)}) or {{value}}") from None
        arms.append({"value": value, "setting": setting, "label": ", ".join(f"{k}={v}" for k, v in values.items()),
                     "overrides": values})
    return arms


SET_KEY = "set"  # the sweep-wide config overrides
VARIED = tuple(ABLATION_BASE)  # every arm sets these: a sweep-wide `set` of one would be overridden, silently


CONFIG_FIELDS = tuple(f.name for f in dataclasses.fields(LegoConfig))


def unknown_field(key: str) -> str | None:
    """None for a config field (lego.base.config.LegoConfig); else what to say of `key`: it is none, and the closest."""
    if key in CONFIG_FIELDS:
        return None
    close = difflib.get_close_matches(key, CONFIG_FIELDS, n=1)
    return "not a config field (lego.base.config.LegoConfig)" + (f"; did you mean {close[0]!r}?" if close else "")


def check_set(overrides: dict[str, Any], where: str) -> None:
    """The sweep-wide overrides name config fields the ablations leave alone (one line otherwise)."""
    for key in overrides:
        if why := unknown_field(key):
            raise UsageError(f"{where}{key}: {why}")
        if key in VARIED:
            raise UsageError(f"{where}{key}: every ablation arm sets it (the shared setup, "
                             "lego.base.config.ABLATION_BASE); expected a field the ablations leave alone, or an "
                             "entry's `overrides`")


NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]*")  # an ablation's name: its results folder, its table's file name


def check_entry(name: str, entry: dict[str, Any], source: str) -> None:
    """What the schema cannot say of one ablation entry, checked before anything runs (one line naming the file and
    the entry): its name is a folder name, `field` and every override are config fields, its values are unique, and
    `reference` is one of them (when not given: the first arm, written into the entry)."""
    where = f"{source}: {ABLATIONS_KEY}.{name}"
    if not NAME.fullmatch(name):
        raise UsageError(f"{source}: {ABLATIONS_KEY}: {name!r} is not an ablation name (expected a letter, then "
                         "letters, digits or _: it names the entry's results folder and table files)")

    def check_field(key: str, what: str) -> None:
        if why := unknown_field(key):
            raise UsageError(f"{where}.{what}: {key!r} is {why}")

    if entry.get("field"):
        check_field(entry["field"], "field")
    if "grid" in entry:
        if entry.get("field"):
            raise UsageError(f"{where}: `field` and `grid` both given; expected one (a grid names its fields)")
        for key in entry["grid"]:
            check_field(key, "grid")
        # (its arms are made where the entry becomes a record, lego.experiments.ablations: the entry stays as written)
    arms = entry_arms(entry, where)
    for key in entry.get("overrides", {}):
        check_field(key, "overrides")
    for i, arm in enumerate(arms):
        for key in arm.get("overrides", {}):
            check_field(key, f"arms[{i}].overrides")
    if entry.get("eval_views") and max(map(int, entry["eval_views"].split(","))) > N_RENDERINGS:
        raise UsageError(f"{where}.eval_views: {entry['eval_views']}: more views than the {N_RENDERINGS} renderings "
                         "per object of the 3D-R2N2 layout")
    values = [a["value"] for a in arms]
    seen: list[Any] = []
    for v in values:
        if any(type(v) is type(w) and v == w for w in seen):
            raise UsageError(f"{where}: the value {v!r} is listed twice (expected each value once; it names one arm)")
        seen.append(v)
    if "reference" not in entry:
        entry["reference"] = values[0]  # the first arm: what every other is compared with
    elif not any(str(entry["reference"]) == str(v) for v in values):
        raise UsageError(f"{where}.reference: {entry['reference']!r} is not one of its values "
                         f"({', '.join(map(repr, values))}); expected the arm the others are compared with")


def load(path: str | os.PathLike | None = None, **overrides: Any) -> dict[str, Any]:
    """The experiment file (config/config.yaml, or $LEGO_EXPERIMENT), `path` merged over it as Snakemake merges a
    --configfile over its configfile (a new ablation entry is added, a setting replaced), then `overrides` over its
    settings (None leaves a setting as it is); validated, with every default filled in."""
    config = read(default_path())
    source = str(default_path())
    if path is not None:
        config, source = merge(config, read(path)), str(path)
    given = {k: v for k, v in overrides.items() if v is not None}
    config.update(given)
    config = validate(config, source, frozenset(given))
    own = users_file(path)
    if own is not None and not config["results"]:  # a user's experiment never writes into the committed results/
        config["results"] = own_results(own, config["preset"], config["data"])
    return config


def users_file(path: str | os.PathLike | None = None) -> Path | None:
    """The experiment file in use when it is a user's own (`path`, else $LEGO_EXPERIMENT), not the committed
    config/config.yaml nor a sweep's effective file; else None."""
    chosen = path if path is not None else os.environ.get(ENV_VAR)
    if not chosen or is_effective(chosen):
        return None
    p = project_path(chosen)
    return None if p.resolve() == (project_root() / CONFIG_FILE).resolve() else p


def own_results(experiment: str | os.PathLike, preset: str, data: str) -> str:
    """The default results folder of a user's experiment file FILE.yaml: results/experiments/FILE (on the `small`
    preset and data/synthetic-small), else results/experiments/FILE-<preset>-<dataset folder>."""
    name = Path(experiment).stem
    dataset = Path(os.path.normpath(str(data))).name
    suffix = "" if (preset, dataset) == ("small", "synthetic-small") else f"-{preset}-{dataset}"
    return str(Path("results") / "experiments" / f"{name}{suffix}")


COMMITTED_RESULTS = Path("results")  # written only by the committed experiment (config/config.yaml)


def check_results_owner(results: str | os.PathLike, path: str | os.PathLike | None) -> None:
    """A UsageError (one line) when a user's own experiment file would write into the committed results/."""
    own = users_file(path)
    if own is not None and project_path(results).resolve() == (project_root() / COMMITTED_RESULTS).resolve():
        raise UsageError(f"--results {results}: the committed results are written only by {CONFIG_FILE}'s "
                         f"experiment, not by {own.name}; expected another folder (by default "
                         f"{own_results(own, 'small', 'data/synthetic-small')}/ and the like), or the entry added to "
                         f"{CONFIG_FILE} itself")


def setting_properties() -> dict[str, dict[str, Any]]:
    """The sweep's settings as the schema declares them (name -> its property: type, default, description)."""
    return {k: v for k, v in schema()["properties"].items() if k != ABLATIONS_KEY}


def effective_file(config: dict[str, Any], settings) -> str:
    """The validated config as JSON in <results>/.sweep/experiment.json, which the workflow's jobs read with
    `--experiment`. One file per results folder, inside it (two folders never share one, whatever their names): a
    sweep of it holds the sweep's lock, and a change of the config (more seeds) keeps the path. No rule's params
    name it (workflow/rules/common.smk): a job's identity is its key or run, never the folder it was asked from."""
    path = Path(settings.sweep_dir) / EFFECTIVE_NAME
    text = json.dumps(config, separators=(",", ":"), default=str)  # in the file's order: a grid's fields keep theirs
    target = project_path(path)
    if not target.is_file() or target.read_text() != text:
        atomic.write_text(target, text)
    return str(path)


def is_effective(path: str | os.PathLike) -> bool:
    """Whether `path` is a sweep's effective file (<results>/.sweep/experiment.json), not a user's experiment file."""
    p = Path(path)
    return p.name == EFFECTIVE_NAME and p.parent.name == SWEEP_FOLDER
