"""Small helpers that keep the tutorial notebooks short: where data and runs live, the LEGO_TINY
switch, "make the dataset if it is missing" and "load the checkpoint if present, else train".

Environment variables (all optional):
    LEGO_TINY=1     tests/CI: the notebooks switch to the tiny dataset, tiny presets and step counts
    LEGO_DATA_DIR   where datasets live (default <repo>/data; `lego.paths`)
    LEGO_RUNS_DIR   where trained runs live (default <repo>/runs)
"""

from __future__ import annotations

import os
from pathlib import Path

from lego.config import LegoConfig
from lego.fingerprint import model_digest
from lego.paths import data_dir, runs_dir

_TRUE = ("1", "true", "yes", "on")


def is_tiny() -> bool:
    """True when the environment asks for the tiny configuration (LEGO_TINY=1), as the notebook tests do."""
    return os.environ.get("LEGO_TINY", "").strip().lower() in _TRUE


def ensure_dataset(preset: str, seed: int = 0) -> Path:
    """The synthetic dataset `preset` ("tiny" or "small") under data_dir()/synthetic-<preset>, generated
    on first use (`python -m lego data synth`; later calls find it and return at once)."""
    from lego.data.synth import PRESETS, generate
    from lego.errors import UsageError

    if preset not in PRESETS:
        raise UsageError(f"dataset preset {preset!r}: expected one of {', '.join(PRESETS)}")
    name = f"synthetic-{preset}" if seed == 0 else f"synthetic-{preset}-seed{seed}"
    return generate(data_dir() / name, PRESETS[preset], seed=seed, progress=True)


def ensure_checkpoint(name: str, cfg: LegoConfig, data: str | os.PathLike, *, preset: str = "custom",
                      progress: bool = True) -> Path:
    """Path of runs_dir()/<name>-<model digest>/model.pt: returned as is if that run finished, resumed
    if it was interrupted, trained with `lego.train.fit` otherwise. The digest
    (`lego.fingerprint.model_digest`) is the sweep's model identity: config, data and training code."""
    from lego.checkpoint import checkpoint_info
    from lego.train import fit

    run = runs_dir() / f"{name}-{model_digest(cfg, data, 8)}"
    model_pt, last = run / "model.pt", run / "checkpoints" / "last.ckpt"
    if model_pt.is_file() and (cfg.max_steps < 0 or checkpoint_info(model_pt).get("global_step", 0) >= cfg.max_steps):
        print(f"loading the trained model from {model_pt}")
        return model_pt
    print(f"training {name} into {run} ({cfg.max_steps} steps)")
    return fit(cfg, data, run, resume=last.is_file(), preset=preset, progress=progress, model_summary=False)
