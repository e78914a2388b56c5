"""The named presets (`paper-m`, `paper-s`, `small`, `small-s`, `tiny`, `tiny-s`) and `--set key=value` overrides
on top of them: `resolve(preset, overrides)` is the config every command and notebook trains. The fields themselves,
with their roles, are `lego.base.config.LegoConfig`."""

from __future__ import annotations

import dataclasses
from dataclasses import fields
from typing import Any, Iterable

from lego.base.config import LegoConfig
from lego.base.errors import UsageError


def _paper_m() -> LegoConfig:
    """LegoFormer-M as published: VGG16 + 3 conv blocks, 8+8 layers of width 768, 12 queries."""
    return LegoConfig()


def _paper_s() -> LegoConfig:
    """LegoFormer-S as published: 49 patch tokens with a 2D sin-cos encoding, single view, 160K steps."""
    return LegoConfig(variant="s", train_views=1, val_views=1, max_steps=160_000)


def _tiny() -> LegoConfig:
    """For tests and nbval: seconds on a laptop CPU. Not meant to learn much."""
    return LegoConfig(
        backbone="cnn", image_size=32, cnn_width=8, cnn_stages=2, m_channels=8, s_channels=8, s_patch=2,
        d_model=32, n_heads=4, d_ff=64, dropout=0.0, n_enc_layers=2, n_dec_layers=2,
        lr=0.01, warmup_steps=10, batch_size=8, max_steps=20, train_views=4, val_views=4,
        val_every_steps=10, log_every_steps=5, num_workers=0,
    )


def _small() -> LegoConfig:
    """For the sweeps on a 2-core CPU: the whole `make tables` job (16 models a seed); its time is in
    docs/results.md.

    Tuned for learning on a CPU budget rather than the paper's 80K steps of batch 128 (see docs/presets.md,
    "The small preset"): AdamW instead of Adagrad, factor biases starting at -1 (fewer voxels clipped
    at the start, where the clip passes no gradient), 48-pixel images, no train-time augmentation
    (the models are under-fitted at this budget; augmentation cost 0.03 IoU); the naive schemes
    predict 8^3 patches (64 of them) instead of 4^3 (512), which would cost ~7x more per step.
    The CNN stem is the dataset's pretrained stem, frozen (stem="pretrained", lego.engine.stem: pretrained once
    on the train split, 2,500 steps), our counterpart of the paper's frozen ImageNet VGG16; every model
    trains its neck, transformer and heads on the stem's cached features, where 6,000 steps of batch 16
    cost what 2,500 steps trained from images did. It trains 7,500 (chosen on the val split for block
    coverage, the share of the object built from blocks visible on their own: 0.454 at 6,000 steps, 0.557
    at 7,500, IoU 0.661 -> 0.674 at 4 views, two seeds; results/TUNING.md). Training delivers an
    exponential moving average of the weights (ema_decay=0.995, chosen on the val split: +0.04 IoU at
    4 views over the last weights). One decoder layer (n_dec_layers=1, two encoder layers): a step costs 0.80x
    of two decoder layers' (benchmarks/bench_step_cost.py), and on the val split (two seeds, 7,500 steps, the
    same stem) it kept IoU (0.673 against 0.678 at 4 views, within the seed spread) and raised block coverage
    (0.669 against 0.578; results/TUNING.md, last section).
    """
    return LegoConfig(
        backbone="cnn", image_size=48, cnn_width=16, cnn_stages=3, m_channels=64, s_channels=16, s_patch=2,
        d_model=128, n_heads=4, d_ff=256, dropout=0.0, n_enc_layers=2, n_dec_layers=1,
        factor_bias_init=-1.0, vox_patch=8, augment=False, stem="pretrained", stem_steps=2500, ema_decay=0.995,
        optimizer="adamw", lr=0.001, warmup_steps=50, batch_size=16, max_steps=7500, train_views=4, val_views=4,
        val_every_steps=100_000, log_every_steps=25, num_workers=0,
    )


def _small_s() -> LegoConfig:
    """LegoFormer-S at the small scale, on the same pretrained stem: 12,000 steps of single views (the
    paper trains -S twice as long as -M, 160K against 80K; here 1.6x `small`'s 7,500). Chosen on the val
    split when `small` trained 6,000 (results/TUNING.md): 6,000 steps reached 0.525 IoU at one view,
    12,000 steps 0.584."""
    return dataclasses.replace(_small(), variant="s", train_views=1, val_views=1, max_steps=12_000)


PRESETS = {
    "paper-m": _paper_m,
    "paper-s": _paper_s,
    "tiny": _tiny,
    "tiny-s": lambda: dataclasses.replace(_tiny(), variant="s", train_views=1, val_views=1),
    "small": _small,
    "small-s": _small_s,
}


def get_preset(name: str) -> LegoConfig:
    if name not in PRESETS:
        raise UsageError(f"unknown preset {name!r}: expected one of {', '.join(PRESETS)}")
    return PRESETS[name]().validate()


def parse_value(text: str) -> Any:
    """Parse an override value as bool, int, float or (failing those) str."""
    low = text.strip().lower()
    if low in ("true", "false"):
        return low == "true"
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def _coerce(key: str, value: Any, expected: str) -> Any:
    """Check (and where unambiguous convert) one override value against its field's type."""
    if isinstance(value, str) and expected != "str":
        value = parse_value(value)
    elif expected == "str" and not isinstance(value, str):
        value = str(value).lower() if isinstance(value, bool) else str(value)  # e.g. devices=4 -> "4"
    if expected == "float" and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    actual = type(value).__name__
    if actual != expected:
        raise UsageError(f"--set {key}={value!r}: expected a value of type {expected}, got {actual}")
    return value


def parse_overrides(items: Iterable[str] | dict[str, Any]) -> dict[str, Any]:
    """`key=value` overrides (or a mapping) as {field: value}, each value typed by its field (bool: true/false; int;
    float, which also takes an int; str: the text as given). Anything else is a one-line UsageError naming the key
    or value."""
    types = {f.name: f.type for f in fields(LegoConfig)}
    if isinstance(items, dict):
        pairs = list(items.items())
    else:
        pairs = []
        for item in items:
            if "=" not in item:
                raise UsageError(f"--set {item!r}: expected key=value")
            key, _, raw = item.partition("=")
            pairs.append((key.strip(), raw.strip()))
    changes: dict[str, Any] = {}
    for key, value in pairs:
        if key not in types:
            raise UsageError(f"--set {key}: unknown config field (see `python -m lego info --preset tiny`)")
        changes[key] = _coerce(key, value, types[key])
    return changes


def apply_overrides(cfg: LegoConfig, items: Iterable[str] | dict[str, Any]) -> LegoConfig:
    """Return a copy of `cfg` with `key=value` overrides applied (`parse_overrides`) and validated: a value the
    model cannot use is a ConfigError naming the field."""
    return dataclasses.replace(cfg, **parse_overrides(items)).validate()


def resolve(preset: str, overrides: Iterable[str] | dict[str, Any] = ()) -> LegoConfig:
    """The one way every command builds its config: a preset, then `--set` overrides."""
    return apply_overrides(get_preset(preset), overrides)
