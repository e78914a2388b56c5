"""The experiment file (config/config.yaml) and its schema (workflow/schemas/config.schema.yaml).

The schema is the one declaration of the sweep's settings and of an ablation entry: Snakemake validates the config
with it (workflow/rules/common.smk), `python -m lego sweep` validates with it and builds its options from the
settings' properties (`setting_options`), and `lego.experiments.ablations` builds its records from the entries.

    load(path=None, **overrides)  -> the validated config, every default filled in
    effective_file(config, dir)   -> a content-addressed copy the workflow's jobs read (`--experiment FILE`)
"""

from __future__ import annotations

import json
import os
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
from lego.base.errors import UsageError
from lego.base.paths import project_path, project_root
from lego.compute.fingerprint import canonical_json

CONFIG_FILE = Path("config") / "config.yaml"
SCHEMA_FILE = Path("workflow") / "schemas" / "config.schema.yaml"
ENV_VAR = "LEGO_EXPERIMENT"  # another experiment file for every reader (tests; `lego job --experiment` sets it)
ABLATIONS_KEY = "ablations"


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
        described = full["properties"].get(path[0], {}).get("description") if len(path) == 1 else None
        if described and e.validator not in ("required", "additionalProperties"):
            message += f" (expected {described})"
        if path and path[0] in options:
            raise UsageError(f"--{path[0].replace('_', '-')} {config[path[0]]}: {message}")
        raise UsageError(f"{source}: {where}: {message}")
    return config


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
    return validate(config, source, frozenset(given))


def setting_properties() -> dict[str, dict[str, Any]]:
    """The sweep's settings as the schema declares them (name -> its property: type, default, description)."""
    return {k: v for k, v in schema()["properties"].items() if k != ABLATIONS_KEY}


def effective_file(config: dict[str, Any], settings) -> str:
    """The validated config as JSON in runs/experiments/<results folder>.json, which the workflow's jobs read with
    `--experiment`. One file per results folder: a sweep of it holds Snakemake's lock, and a change of the config
    (more seeds) keeps the path, so Snakemake's params trigger does not re-run every job for it."""
    slug = os.path.normpath(settings.results).strip(os.sep).replace(os.sep, "_").replace(".", "_") or "results"
    path = Path(settings.models).parent / "experiments" / f"{slug}.json"
    text = canonical_json(config)
    target = project_path(path)
    if not target.is_file() or target.read_text() != text:
        atomic.write_text(target, text)
    return str(path)
