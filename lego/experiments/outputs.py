"""Whether an output of the workflow that is on disk is a complete one of this plan, and what to do with one that is not.

Snakemake decides what to run from the files that are there: an output present is done. This module makes "present"
mean "complete and of this plan": before Snakemake looks (workflow/rules/common.smk, in the main process of a real
run), every output that is damaged (truncated, unreadable) or made by other inputs (another model key, notebook or
parameters) is moved aside into `<folder>/.replaced/` (never deleted: a wrong verdict loses nothing), so Snakemake
remakes it. A dry run moves nothing and lists them instead.

    metrics.json   of a report: readable, its parameters' hash, its model's key and its notebook's digest
    cache.json     of a model: readable, its key, and model.pt beside it a readable zip (torch.save's format)
    stem.json      of a stem: readable, its key
    <name>.ipynb   of a tutorial: a readable notebook whose inputs' digest is the one recorded in it, .html beside it
    confirmation/evaluation.json   of a run: readable, of its model, of the confirmation set as it is, per_object beside it
"""

from __future__ import annotations

import csv
import gzip
import hashlib
import json
import os
import shutil
import time
import zipfile
import zlib
from pathlib import Path
from typing import Any, Iterable

from lego.base import atomic
from lego.base.atomic import read_json
from lego.compute.fingerprint import WEIGHTS_CHECKSUM, describe_key_mismatch, file_sha256, same_model

REPLACED = ".replaced"  # where an output that is not complete goes
CONFIRMATION_FOLDER = "confirmation"  # a run folder's subfolder: its model scored on the confirmation test set
CONFIRMATION_DONE = "evaluation.json"  # in it, written last (lego.experiments.confirmation)
PER_OBJECT_FILE = "per_object.csv.gz"  # a run's per-object scores (lego.experiments.measure)
DIGEST_KEY = "lego_inputs"  # an executed tutorial's metadata: the digest of what it loaded


def file_digest(paths: Iterable[str | os.PathLike]) -> str:
    """SHA-256 (16 hex digits) of the files' names and bytes, in the order given (a missing file counts as absent)."""
    h = hashlib.sha256()
    for p in paths:
        p = Path(p)
        h.update(p.name.encode() + b"\0")
        if p.is_file():
            h.update(p.read_bytes())
        h.update(b"\1")
    return h.hexdigest()[:16]


PNG_END = b"IEND\xaeB`\x82"  # a PNG's last chunk: a file cut short lacks it


def file_problem(path: Path) -> str | None:
    """Why the file at `path` is not a complete one of its kind (by its name's ending), or None: JSON and notebooks
    parse, a .csv.gz decompresses to the end and has a header, a .csv is a table of one width, a PNG ends with its IEND
    chunk, an HTML page with </html>, any other file is not empty; a CSV, Markdown or LaTeX file ends its last line."""
    name = path.name
    try:
        if not path.is_file():
            return f"{name} is missing"
        if name.endswith((".json", ".ipynb")):
            data = read_json(path)
            if data is None or (name.endswith(".ipynb") and not isinstance(data.get("cells"), list)):
                return f"{name} is not readable JSON (truncated?)"
        elif name.endswith(".csv.gz"):
            with gzip.open(path, "rt", newline="") as f:
                header = f.readline()
                while f.read(1 << 20):  # to the end: a cut stream raises EOFError there
                    pass
            if "," not in header:
                return f"{name} has no CSV header"
        elif name.endswith(".csv"):
            with path.open(newline="") as f:
                rows = list(csv.reader(f))
            if not rows or len(rows[0]) < 2 or any(len(r) != len(rows[0]) for r in rows):
                return f"{name} is not a whole CSV table (a row of another width: truncated?)"
        elif name.endswith(".png"):
            data = path.read_bytes()
            if not data.startswith(b"\x89PNG\r\n\x1a\n") or not data.endswith(PNG_END):
                return f"{name} is not a whole PNG image (truncated?)"
        elif name.endswith(".html"):
            with path.open("rb") as f:
                f.seek(max(0, path.stat().st_size - 4096))
                if b"</html>" not in f.read().lower():
                    return f"{name} is not a whole HTML page (truncated?)"
        elif path.stat().st_size == 0:
            return f"{name} is empty"
        if name.endswith((".csv", ".md", ".tex")) and not path.read_bytes().endswith(b"\n"):
            return f"{name} does not end its last line (truncated?)"  # every one the collector writes does
    except (OSError, EOFError, ValueError, zlib.error, UnicodeDecodeError) as err:
        return f"{name} is not readable ({err.__class__.__name__}: truncated?)"
    return None


RUN_FILES = ("status.json", "config.json", "notebook.ipynb", PER_OBJECT_FILE)  # what a finished report leaves beside
# its metrics.json (lego.experiments.tasks.report, lego.experiments.measure); its figures and 3D scenes are checked
# where present


def run_folder_problem(run_dir: Path) -> str | None:
    """Why a report's run folder is not whole: a file it must hold missing or damaged, or a figure or scene cut short."""
    for name in RUN_FILES:
        if why := file_problem(run_dir / name):
            return why + (" (its report was stopped before it ended)" if name == "status.json" and "missing" in why
                          else "")
    for extra in [*sorted(run_dir.glob("figures/*.png")), *sorted(run_dir.glob("*.html"))]:
        if why := file_problem(extra):
            return why
    return None


def report_problem(run, notebook_digest: str) -> str | None:
    """Why the run's metrics.json is not a complete output of this plan (None: it is)."""
    m = read_json(run.metrics_path)
    if m is None:
        return "not readable JSON (truncated?)"
    if "overall" not in m or m.get("ablation") != run.ablation:
        return "not the metrics of this run"
    if m.get("params_hash") != run.params_hash:
        return "made with other parameters"
    if not same_model((m.get("model") or {}).get("key"), run.model_key):
        return describe_key_mismatch(m) or f"made by model {(m.get('model') or {}).get('key')}, this plan trains {run.model_key}"
    if why := run_folder_problem(run.run_dir):
        return why
    status = read_json(run.run_dir / "status.json") or {}
    if status.get("notebook_digest") != notebook_digest:
        return "made by another version of its notebook"
    return None


def confirmation_problem(run, fingerprint: str) -> str | None:
    """Why <run>/confirmation/ is not a complete scoring of the run's model on the confirmation set as it is now
    (`fingerprint`, `lego.compute.fingerprint.data_fingerprint`; "" while the set is not there); None: it is. A
    scoring stands while its set is not there to compare with (a fresh clone: the workflow makes the synthetic set
    from its seed only when a scoring is missing), as a present output stands without its inputs."""
    folder = run.run_dir / CONFIRMATION_FOLDER
    done = read_json(folder / CONFIRMATION_DONE)
    if not isinstance(done, dict):
        return f"{CONFIRMATION_DONE} is not readable JSON (truncated?)"
    if not same_model(done.get("model_key"), run.model_key):
        return f"scores model {done.get('model_key')}, this plan trains {run.model_key}"
    if fingerprint and done.get("data_fingerprint") != fingerprint:
        return f"scored on another confirmation set (fingerprint {done.get('data_fingerprint')}, now {fingerprint})"
    return file_problem(folder / PER_OBJECT_FILE)


def model_problem(folder: Path, key: str) -> str | None:
    record = read_json(folder / "cache.json")
    if record is None:
        return "cache.json is not readable JSON"
    if not same_model(record.get("key"), key):
        return f"cache.json names model {record.get('key')}"
    try:
        with zipfile.ZipFile(folder / "model.pt") as z:
            z.namelist()
    except (OSError, zipfile.BadZipFile) as err:
        return f"model.pt is not a readable checkpoint ({err})"
    recorded = record.get(WEIGHTS_CHECKSUM)
    if recorded is not None and file_sha256(folder / "model.pt") != recorded:  # (older caches recorded none)
        return f"model.pt does not match the checksum cache.json recorded ({str(recorded)[:12]}...): damaged"
    return None


def stem_problem(folder: Path, key: str) -> str | None:
    record = read_json(folder / "stem.json")
    if record is None:
        return "stem.json is not readable JSON"
    return None if record.get("key", key) == key else f"stem.json names stem {record.get('key')}"


def tutorial_problem(notebook: Path, digest: str) -> str | None:
    try:
        meta = json.loads(notebook.read_text()).get("metadata", {})
    except (OSError, ValueError):
        return "not a readable notebook"
    if meta.get(DIGEST_KEY) != digest:
        return "executed from other inputs (its notebook, weights or data changed)"
    html = notebook.with_suffix(".html")
    if not html.is_file() or html.stat().st_size == 0:
        return "its .html export is missing"
    if why := file_problem(html):
        return f"its .html export: {why}"
    return None


def tables_problem(results: Path, ablations: list[str]) -> str | None:
    """Why the tables of a results folder are not whole: tables.md empty or cut short, a table file (.md, .csv, .tex)
    or figure of an ablation in the plan missing or damaged. (A file a user edited by hand is `collect`'s to keep.)"""
    if why := file_problem(results / "tables.md"):
        return why
    if not (results / "tables.md").read_text(errors="replace").startswith("# Tables"):
        return "tables.md is not the collector's (no '# Tables' heading)"
    for name in ablations:
        for ext in ("md", "csv", "tex"):
            if why := file_problem(results / f"{name}.{ext}"):
                return why
        if why := file_problem(results / "figures" / f"{name}.png"):
            return f"figures/{why}"
    for png in sorted((results / "figures").glob("*.png")):
        if why := file_problem(png):
            return f"figures/{why}"
    return None


RULE_OUTPUTS = ("metrics.json", CONFIRMATION_DONE, "cache.json", "stem.json")  # in a folder `incomplete_outputs` names


def output_of(path: Path) -> Path:
    """The rule output that `path` (a file or a folder `incomplete_outputs` names) stands for."""
    if path.is_dir():
        return next((path / n for n in RULE_OUTPUTS if (path / n).exists()), path)
    return path


def move_aside(path: Path) -> Path:
    """Move `path` (a file or folder) into <its folder>/.replaced/<name>.<time>; -> where it went."""
    target = path.parent / REPLACED / f"{path.name}.{time.strftime('%Y%m%d-%H%M%S')}"
    target.parent.mkdir(parents=True, exist_ok=True)
    n = 0
    while target.exists():
        n += 1
        target = target.with_name(f"{target.name}.{n}")
    shutil.move(str(path), str(target))
    return target


def incomplete_outputs(plan, notebook_digests: dict[str, str], tutorial_digests: dict[str, str],
                       tutorials_dir: Path, baselines: Path,
                       confirmation_fingerprint: str | None = None) -> list[tuple[Path, str]]:
    """[(what to move aside, why)] of every output of the plan that is present but not complete. The tables are
    complete when every run they are made from is: a report remade (or new: more seeds) makes them again.
    `confirmation_fingerprint`: the confirmation set's, when the plan scores every run on it (else None)."""
    found: list[tuple[Path, str]] = []
    runs_missing = not baselines.is_file()
    for run in plan.runs:
        if run.metrics_path.exists():
            why = report_problem(run, notebook_digests[run.ablation])
            if why:
                found.append((run.run_dir, why))
                runs_missing = True
                continue  # its confirmation folder goes with it
        else:
            runs_missing = True
        if confirmation_fingerprint is not None:
            if (run.run_dir / CONFIRMATION_FOLDER / CONFIRMATION_DONE).exists():
                why = confirmation_problem(run, confirmation_fingerprint)
                if why:
                    found.append((run.run_dir / CONFIRMATION_FOLDER, why))
                    runs_missing = True
            else:
                runs_missing = True
    if baselines.exists() and (why := file_problem(baselines)):
        found.append((baselines, why))
        runs_missing = True
    tables = plan.tables_path()
    if tables.exists() and runs_missing:
        found.append((tables, "a run or the baselines it is made from is missing or made again"))
    elif tables.exists() and (why := tables_problem(tables.parent, sorted({r.ablation for r in plan.runs}))):
        found.append((tables, why))
    for m in plan.models.values():
        if m.done_path.exists():
            why = model_problem(m.folder, m.key)
            if why:
                found.append((m.folder, why))
    for key in plan.stems:
        folder = plan.stem_path(key).parent
        if (folder / "stem.json").exists():
            why = stem_problem(folder, key)
            if why:
                found.append((folder, why))
    for name, digest in tutorial_digests.items():
        nb = tutorials_dir / f"{name}.ipynb"
        if nb.exists():
            why = tutorial_problem(nb, digest)
            if why:
                found.append((nb, why))
    return found


def record_digest(notebook: Path, digest: str, root: Path | None = None) -> None:
    """Write the inputs' digest into an executed notebook's metadata (atomically); with `root`, papermill's
    input and output paths there are made relative to it (an executed copy names no path of the machine that made it)."""
    nb: dict[str, Any] = json.loads(notebook.read_text())
    nb.setdefault("metadata", {})[DIGEST_KEY] = digest
    papermill = nb["metadata"].get("papermill") or {}
    for key in ("input_path", "output_path") if root is not None else ():
        path = Path(str(papermill.get(key, "")))
        if path.is_absolute() and path.is_relative_to(root):
            papermill[key] = path.relative_to(root).as_posix()
    atomic.write_text(notebook, json.dumps(nb, indent=1, ensure_ascii=False) + "\n")
