"""What the golden tests compute (tests/test_golden.py): short tiny trainings of every variant and scheme, the stem's
pretraining and one evaluation, each reduced to a few numbers that change when the computation changes.

Everything runs on one torch thread, on a dataset the fixture builds (tests/data_fixtures.py, seeded), so a run on
another machine differs from the committed numbers by float rounding only (see TOLERANCE in tests/test_golden.py).
"""

from __future__ import annotations

import csv
import dataclasses
from pathlib import Path
from typing import Any

import torch

from lego.base.config import LegoConfig
from lego.base.presets import resolve
from lego.compute.fingerprint import model_key
from lego.engine.evaluate import evaluate
from lego.engine.stem import ensure_stem, fit_with_stem, stem_key
from lego.jobs.baselines import evaluate_baselines
from lego.model import build_model

DATA_OBJECTS = {"n_train": 2, "n_val": 1, "n_test": 1}  # per category (3 categories) of make_r2n2_dataset
STEPS = 4  # training steps of each case: a few optimizer updates past the initialisation
# The tiny preset, a few steps of batch 4; the patch schemes at 8^3 patches (64 decoder outputs, as `small`), so
# the autoregressive Naive scheme decodes in milliseconds.
BASE = {"max_steps": STEPS, "batch_size": 4, "val_every_steps": 1000, "log_every_steps": 1, "num_workers": 0,
        "warmup_steps": 2}
TRAININGS = {  # case -> (preset, overrides)
    "m_lego": ("tiny", {}),
    "s_lego": ("tiny-s", {}),
    "m_naive": ("tiny", {"scheme": "naive", "vox_patch": 8}),
    "m_naive_nar": ("tiny", {"scheme": "naive_nar", "vox_patch": 8}),
    "m_naive_full": ("tiny", {"scheme": "naive_full"}),
    "m_shared_layers": ("tiny", {"share_layers": True}),
    # the small presets' path: a frozen pretrained stem, training on its cached features, EMA and AdamW
    "m_on_stem": ("tiny", {"stem": "pretrained", "stem_steps": 3, "ema_decay": 0.9, "optimizer": "adamw",
                           "factor_bias_init": -1.0}),
}
EVAL_CASE = "m_lego"  # the trained case that is evaluated
EVAL_VIEWS = [1, 2, 4]
EVAL_SEED = 0
EVAL_FACTOR_BIAS = -1.0  # small parts at initialisation: a volume with surfaces (else the F-score is 0)
TAU = 0.3


def training_config(case: str) -> LegoConfig:
    preset, overrides = TRAININGS[case]
    return resolve(preset, {**BASE, **overrides})


# Parameters whose gradient is zero in exact arithmetic are left out of the weight statistics: a conv bias before a
# BatchNorm (the norm subtracts it again) and the key bias of attention (softmax ignores it). Their gradient is
# rounding noise, which Adagrad and AdamW scale up to a full step of +-lr: they differ by ~1e-2 between one and two
# threads, every other tensor by ~1e-6 (measured; see TOLERANCE in tests/test_golden.py). Every bias, and the
# BatchNorm statistics that follow those biases, are left out for that reason; what the biases do is in the losses.
NOISE_SUFFIXES = ("bias", "running_mean", "running_var", "num_batches_tracked")


def weight_stats(state: dict[str, torch.Tensor]) -> dict[str, dict[str, float]]:
    """{group: {"sum", "abs_sum", "norm"}} of the floating-point tensors of `state` but the NOISE_SUFFIXES ones,
    grouped by the first two parts of their names (e.g. "embedding.stem", "encoder.layers"), in float64."""
    groups: dict[str, list[torch.Tensor]] = {}
    for name, t in state.items():
        if t.is_floating_point() and not name.endswith(NOISE_SUFFIXES):
            groups.setdefault(".".join(name.split(".")[:2]), []).append(t.detach().double().flatten())
    out = {}
    for group, parts in sorted(groups.items()):
        flat = torch.cat(parts)  # (n,)
        out[group] = {"sum": float(flat.sum()), "abs_sum": float(flat.abs().sum()), "norm": float(flat.norm())}
    return out


def training_losses(run_dir: Path) -> list[float]:
    """The training loss of every step of a run folder's metrics.csv (log_every_steps=1)."""
    with open(run_dir / "metrics.csv", newline="") as f:
        return [float(row["train_loss"]) for row in csv.DictReader(f) if row.get("train_loss")]


def train_case(case: str, data: Path, workdir: Path) -> dict[str, Any]:
    """One case's training -> {"key", "losses", "weights": weight_stats of model.pt}; the run stays in workdir/case."""
    cfg = training_config(case)
    path = fit_with_stem(cfg, data, workdir / case, stem_cache=workdir / "stems", preset="custom", progress=False,
                         model_summary=False)
    state = torch.load(path, map_location="cpu", weights_only=True)["state_dict"]
    return {"key": model_key(cfg, data), "losses": training_losses(workdir / case), "weights": weight_stats(state)}


def stem_case(data: Path, workdir: Path) -> dict[str, Any]:
    """The stem pretraining of the m_on_stem case -> {"key", "losses" of the pretraining, "weights" of the stem,
    "features" of the train split}."""
    cfg = training_config("m_on_stem")
    stem = ensure_stem(cfg, data, workdir / "stems", preset="custom")
    feats = torch.from_numpy(stem.features("train").features[:].copy()).double()  # (n, 24, c, h, w)
    return {"key": stem_key(cfg, data), "losses": training_losses(stem.folder / "run"),
            "weights": weight_stats(stem.state_dict()),
            "features": {"sum": float(feats.sum()), "abs_sum": float(feats.abs().sum()), "norm": float(feats.norm())}}


def eval_cases(data: Path) -> dict[str, Any]:
    """The test split at EVAL_VIEWS for an untrained EVAL_CASE model from torch.manual_seed(EVAL_SEED) (its weights
    are the same on every CPU, unlike a trained model's: see NOISE_SUFFIXES), and the two baselines at TAU."""
    cfg = replace_config(training_config(EVAL_CASE), factor_bias_init=EVAL_FACTOR_BIAS)
    torch.manual_seed(EVAL_SEED)
    model = build_model(cfg).eval()
    results = evaluate(model, cfg, data, EVAL_VIEWS, split="test", per_object=True, device="cpu")
    model_scores = {f"{k}views": {m: results["overall"][str(k)][m] for m in ("iou", "fscore", "block_coverage")}
                    for k in EVAL_VIEWS}
    raw = evaluate_baselines(data, split="test", tau=TAU)
    base = {f"{name}.{rule}": {"threshold": r["threshold"], "iou": r["overall"]["all"]["iou"],
                               "fscore": r["overall"]["all"]["fscore"]}
            for name, rules in raw["baselines"].items() for rule, r in rules.items()}
    return {EVAL_CASE: model_scores, "baselines": base}


def replace_config(cfg: LegoConfig, **changes: Any) -> LegoConfig:
    return dataclasses.replace(cfg, **changes).validate()
