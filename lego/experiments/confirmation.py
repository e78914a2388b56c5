"""Every finished run's model scored on the confirmation test set (evaluation only): `python -m lego confirm`.

A run folder results/<ablation>/<run>/ holds what its model scored on the development split (per_object.csv.gz,
metrics.json). This adds, beside it,

    <run>/confirmation/per_object.csv.gz   the same per-object file (`lego.experiments.measure.per_object_csv`) on
                                           the confirmation set (`lego.data.synth.confirmation_excerpt`)
    <run>/confirmation/evaluation.json     written last: the data's fingerprint, the view counts, the overall means

The model is the run's own (metrics.json "model" "key", under the models cache), never retrained. A run whose
evaluation.json names the same data fingerprint and view counts is done and skipped. The discussion reads these
files with `evaluation="confirmation"` (`lego.experiments.discussion`).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Iterable

from lego.base import atomic
from lego.base.atomic import read_json
from lego.base.errors import DataError, UsageError
from lego.base.paths import project_path
from lego.compute.fingerprint import data_fingerprint
from lego.experiments.ablations import ABLATIONS
from lego.experiments.measure import PER_OBJECT_FILE, per_object_csv
from lego.experiments.outputs import CONFIRMATION_DONE as DONE_FILE
from lego.experiments.outputs import CONFIRMATION_FOLDER as FOLDER


def run_folders(results_dir: str | os.PathLike, only: Iterable[str] | None = None) -> list[Path]:
    """The finished run folders (with metrics.json) of the ablations in `only` (default all), in a fixed order."""
    results = project_path(results_dir)
    names = list(ABLATIONS) if only is None else list(only)
    unknown = [n for n in names if n not in ABLATIONS]
    if unknown:
        raise UsageError(f"ablation {unknown[0]!r}: expected one of {', '.join(ABLATIONS)}")
    return [f for n in names if (results / n).is_dir() for f in sorted((results / n).iterdir())
            if (f / "metrics.json").is_file()]


def is_done(run_dir: Path, fingerprint: str, views: list[int]) -> bool:
    done = read_json(run_dir / FOLDER / DONE_FILE)
    return (isinstance(done, dict) and done.get("data_fingerprint") == fingerprint and done.get("views") == views
            and (run_dir / FOLDER / PER_OBJECT_FILE).is_file())


def evaluate_run(run_dir: str | os.PathLike, data_dir: str | os.PathLike, models_dir: str | os.PathLike,
                 *, device: str = "cpu") -> dict[str, Any]:
    """Score one run's model on `data_dir`'s test split at the run's view counts; write its confirmation folder.
    Returns the evaluation.json content (with "skipped": True when it was already there)."""
    from lego.engine.checkpoint import load_model
    from lego.engine.evaluate import evaluate, json_safe

    run_dir, data = project_path(run_dir), project_path(data_dir)
    metrics = read_json(run_dir / "metrics.json")
    if not isinstance(metrics, dict):
        raise DataError(f"{run_dir / 'metrics.json'}: unreadable; expected a finished run's metrics")
    key = (metrics.get("model") or {}).get("key")
    if not key:
        raise DataError(f"{run_dir / 'metrics.json'}: no model key (\"model\": {{\"key\": ...}}); expected a run of "
                        "the sweep, whose model is in the models cache")
    views = [int(k) for k in metrics.get("views", [])]
    fingerprint = data_fingerprint(data)
    if is_done(run_dir, fingerprint, views):
        return {**read_json(run_dir / FOLDER / DONE_FILE), "skipped": True}
    path = project_path(models_dir) / key / "model.pt"
    if not path.is_file():
        raise DataError(f"{path}: missing, the model of run {run_dir.name}; expected the models cache the sweep "
                        "trained it into (--models)")
    model, cfg = load_model(path)
    results = evaluate(model, cfg, data, views, split="test", per_object=True, device=device)
    folder = run_dir / FOLDER
    atomic.write_bytes(folder / PER_OBJECT_FILE, per_object_csv(results["per_object"]))
    done = {"data_dir": str(data_dir), "data_fingerprint": fingerprint, "views": views, "model_key": key,
            "n_objects": results["meta"]["n_objects"], "overall": results["overall"]}
    atomic.write_json(folder / DONE_FILE, json_safe(done))  # NaN (block coverage of the naive schemes) -> null
    return done
