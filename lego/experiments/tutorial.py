"""Small helpers that keep the tutorial notebooks short: where data and runs live, the LEGO_TINY
switch, "make the dataset if it is missing" and "load the trained model if present, else train" (from the
model cache the ablation sweep shares, so a tutorial reuses a model `make tables` trained).

Environment variables (all optional):
    LEGO_TINY=1     tests/CI: the notebooks switch to the tiny dataset, tiny presets and step counts
    LEGO_DATA_DIR   where datasets live (default <repo>/data; `lego.base.paths`)
    LEGO_RUNS_DIR   where trained runs live (default <repo>/runs)
"""

from __future__ import annotations

import os
from pathlib import Path

from lego.base.config import LegoConfig
from lego.base.paths import data_dir, runs_dir

_TRUE = ("1", "true", "yes", "on")


def is_tiny() -> bool:
    """True when the environment asks for the tiny configuration (LEGO_TINY=1), as the notebook tests do."""
    return os.environ.get("LEGO_TINY", "").strip().lower() in _TRUE


def ensure_dataset(preset: str, seed: int = 0) -> Path:
    """The synthetic dataset `preset` ("tiny" or "small") under data_dir()/synthetic-<preset>, generated
    on first use (`python -m lego data synth`; later calls find it and return at once)."""
    from lego.data.synth import PRESETS, generate
    from lego.base.errors import UsageError

    if preset not in PRESETS:
        raise UsageError(f"dataset preset {preset!r}: expected one of {', '.join(PRESETS)}")
    name = f"synthetic-{preset}" if seed == 0 else f"synthetic-{preset}-seed{seed}"
    return generate(data_dir() / name, PRESETS[preset], seed, progress=True)  # once, under its lock


def ensure_checkpoint(name: str, cfg: LegoConfig, data: str | os.PathLike, *, preset: str = "custom",
                      progress: bool = True) -> Path:
    """model.pt of `cfg` trained on `data`, from the shared model cache runs_dir()/models (the one the
    ablation sweep fills, `lego.jobs.model_cache`): returned at once if that model was trained before (by a
    tutorial or by `make tables`), resumed if its training was interrupted, trained otherwise. The
    cache key (`lego.compute.fingerprint.model_key`) is the model identity: config, data and training code;
    `name` only labels the message."""
    from lego.compute.fingerprint import model_key
    from lego.jobs.model_cache import train_or_load

    folder = runs_dir() / "models" / model_key(cfg, data)
    if (folder / "cache.json").is_file():
        print(f"{name}: loading the trained model from {folder / 'model.pt'}")
    else:
        print(f"{name}: training into {folder} ({cfg.max_steps} steps)")
    _, info = train_or_load(cfg, data, runs_dir() / "models", preset=preset, progress=progress)
    return Path(info["path"])
