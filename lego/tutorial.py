"""Small helpers that keep the tutorial notebooks short: where data and runs live, the LEGO_TINY
switch, "make the dataset if it is missing" and "load the checkpoint if present, else train".

Environment variables (all optional):
    LEGO_TINY=1     tests/CI: the notebooks switch to the tiny dataset, tiny presets and step counts
    LEGO_DATA_DIR   where datasets live (default <repo>/data)
    LEGO_RUNS_DIR   where trained runs live (default <repo>/runs)
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

from lego.config import LegoConfig

_TRUE = ("1", "true", "yes", "on")


def is_tiny() -> bool:
    """True when the environment asks for the tiny configuration (LEGO_TINY=1), as the notebook tests do."""
    return os.environ.get("LEGO_TINY", "").strip().lower() in _TRUE


def repo_root() -> Path:
    """The checkout holding this package (editable install), else the current folder."""
    here = Path(__file__).resolve().parents[1]
    return here if (here / "pyproject.toml").is_file() else Path.cwd()


def data_dir() -> Path:
    return Path(os.environ.get("LEGO_DATA_DIR") or repo_root() / "data")


def runs_dir() -> Path:
    return Path(os.environ.get("LEGO_RUNS_DIR") or repo_root() / "runs")


def ensure_dataset(preset: str, seed: int = 0) -> Path:
    """The synthetic dataset `preset` ("tiny" or "small") under data_dir()/synthetic-<preset>, generated
    on first use (`python -m lego data synth`; later calls find it and return at once)."""
    from lego.data.synth import PRESETS, generate
    from lego.errors import UsageError

    if preset not in PRESETS:
        raise UsageError(f"dataset preset {preset!r}: expected one of {', '.join(PRESETS)}")
    name = f"synthetic-{preset}" if seed == 0 else f"synthetic-{preset}-seed{seed}"
    return generate(data_dir() / name, PRESETS[preset], seed=seed, progress=True)


def config_hash(cfg: LegoConfig) -> str:
    """8 hex digits identifying the trained model a config asks for (`lego.config.model_identity`: the
    model, training and hardware fields; logging and the test-time threshold do not count)."""
    from lego.config import model_identity

    return hashlib.sha256(json.dumps(model_identity(cfg), sort_keys=True).encode()).hexdigest()[:8]


def ensure_checkpoint(name: str, cfg: LegoConfig, data: str | os.PathLike, *, preset: str = "custom",
                      progress: bool = True) -> Path:
    """Path of runs_dir()/<name>-<config hash>/model.pt: returned as is if that run finished, resumed
    if it was interrupted, trained with `lego.train.fit` otherwise."""
    from lego.checkpoint import checkpoint_info
    from lego.train import fit

    run = runs_dir() / f"{name}-{config_hash(cfg)}"
    model_pt, last = run / "model.pt", run / "checkpoints" / "last.ckpt"
    if model_pt.is_file() and (cfg.max_steps < 0 or checkpoint_info(model_pt).get("global_step", 0) >= cfg.max_steps):
        print(f"loading the trained model from {model_pt}")
        return model_pt
    print(f"training {name} into {run} ({cfg.max_steps} steps)")
    return fit(cfg, data, run, resume=last.is_file(), preset=preset, progress=progress, model_summary=False)
