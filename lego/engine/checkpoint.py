"""Trained-model checkpoints: a plain dict any PyTorch can read with `torch.load(path, weights_only=True)`.

    {"format": "lego-model-1", "config": cfg.to_dict(), "state_dict": model.state_dict(),
     "preset": str, "git_commit": str, "global_step": int, ...}

(`lego.engine.train.fit` adds "finished": True to the model.pt it writes when training has reached its end; the
copies it writes at each checkpoint have no such key.)

`load_model` also accepts a Lightning checkpoint of `lego.engine.lit.LitLegoFormer` (e.g. RUN_DIR/checkpoints/
last.ckpt): its config is in "hyper_parameters" and its weights carry a "model." prefix (those of the weights'
moving average, "ema.module.", when the run kept one: config field ema_decay).
A checkpoint can be checked against a requested preset: only the fields whose role is "model"
(`lego.base.config.model_fields()`) must agree; training, hardware, logging and evaluation fields may differ.
"""

from __future__ import annotations

import os
import pickle
import subprocess
import warnings
from pathlib import Path
from typing import Any

import torch

from lego.base.atomic import torch_save
from lego.base.config import LegoConfig, model_fields, read_fields
from lego.base.errors import DataError, UsageError
from lego.base.presets import resolve

FORMAT = "lego-model-1"



def git_commit(path: str | os.PathLike | None = None) -> str:
    """`git rev-parse HEAD` of the repository holding `path` (default: this package), or "unknown"."""
    where = Path(path) if path is not None else Path(__file__).resolve().parent
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=where, capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return out.stdout.strip() if out.returncode == 0 and out.stdout.strip() else "unknown"


def save_model(path: str | os.PathLike, model: torch.nn.Module, cfg: LegoConfig, *, preset: str = "custom",
               commit: str | None = None, **extra: Any) -> Path:
    """Write the plain-dict checkpoint atomically (lego.base.atomic) and return its path."""
    path = Path(path)
    state = {k: v.detach().cpu() for k, v in model.state_dict().items()}
    payload = {"format": FORMAT, "config": cfg.to_dict(), "state_dict": state, "preset": preset,
               "git_commit": commit if commit is not None else git_commit(), **extra}
    return torch_save(payload, path)


class CheckpointError(DataError):
    """A checkpoint file that cannot be used: `path`, and `why` (what is wrong with it, without the path). Its
    message is "PATH: WHY; EXPECTED"; a caller that knows how to remake the file (`lego.jobs.model_cache`) says so
    instead of EXPECTED."""

    def __init__(self, path: Path, why: str, expected: str):
        super().__init__(f"{path}: {why}; {expected}")
        self.path, self.why = path, why


_EXPECTED = "expected a model.pt or .ckpt written by `python -m lego train`"


def load_quietly(path: Path, **kwargs) -> Any:
    """`torch.load(path, map_location="cpu", **kwargs)` without torch's warning about a plain pickle's protocol
    (which comes before the error such a file raises); a file this process may not read is a CheckpointError
    that says so, not a "corrupt" file."""
    try:
        handle = open(path, "rb")  # noqa: SIM115 - closed below; torch.load reads from it
    except OSError as err:
        raise CheckpointError(path, f"cannot be read ({err.strerror or type(err).__name__})",
                              "expected a file this user may read (check its permissions and owner)") from None
    with handle, warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Detected pickle protocol")
        return torch.load(handle, map_location="cpu", **kwargs)


def read_checkpoint(path: str | os.PathLike) -> dict[str, Any]:
    """-> {"config": dict, "state_dict": {...}, "preset": str, "git_commit": str, ...}, from our format or a
    Lightning checkpoint of LitLegoFormer. Always `weights_only=True`; a bad file is a one-line DataError
    (a CheckpointError: one that cannot be read, or that is truncated, corrupt or not a PyTorch file)."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: checkpoint not found (expected a model.pt or a Lightning .ckpt file)")
    try:
        raw = load_quietly(path, weights_only=True)
    except CheckpointError:
        raise
    except Exception as err:  # unpickling errors come in many types
        # torch's own text may advise weights_only=False, i.e. running the file's code: never pass that on
        first = str(err).strip().split(". ")[0].splitlines()[0][:160] if str(err).strip() else ""
        if isinstance(err, pickle.UnpicklingError) or "weights" in first.lower() or not first:
            why = ("not a lego checkpoint (not a PyTorch file of tensors and plain data; lego never unpickles "
                   "anything else)")
        else:
            why = f"truncated or corrupt ({first})"
        raise CheckpointError(path, why, _EXPECTED) from None
    if not isinstance(raw, dict):
        raise DataError(f"{path}: checkpoint holds a {type(raw).__name__}, expected a dict with config and state_dict")
    if "hyper_parameters" in raw and "config" in raw.get("hyper_parameters", {}):  # Lightning checkpoint
        hp = raw["hyper_parameters"]
        # a run with ema_decay > 0 delivers its moving average ("ema.module.*", lego.engine.lit.LitLegoFormer.ema)
        averaged = raw["state_dict"].get("ema.n_averaged")
        prefix = "ema.module." if averaged is not None and int(averaged) > 0 else "model."
        state = {k[len(prefix):]: v for k, v in raw["state_dict"].items() if k.startswith(prefix)}
        return {"format": "lightning", "config": hp["config"], "state_dict": state,
                "preset": hp.get("preset", "custom"), "git_commit": "unknown", "global_step": raw.get("global_step")}
    if "config" not in raw or "state_dict" not in raw:
        raise DataError(f"{path}: checkpoint has keys {sorted(raw)[:6]}, expected 'config' and 'state_dict'")
    return raw


def expected_config(expected: str | LegoConfig | None, overrides=()) -> tuple[str | None, LegoConfig | None]:
    """A preset name (+ overrides) or a LegoConfig -> (label, config) to check a checkpoint against."""
    if expected is None:
        return None, None
    if isinstance(expected, LegoConfig):
        return "the given config", expected
    return f"preset {expected!r}", resolve(expected, overrides)


def check_config(path: str | os.PathLike, ckpt_cfg: LegoConfig, ckpt_preset: str,
                 expected: str | LegoConfig | None, overrides=()) -> None:
    """UsageError naming the first architecture field where the checkpoint differs from the request (of those the
    requested config's code reads: Naive-nAR's model is the same at any n_queries)."""
    label, want = expected_config(expected, overrides)
    if want is None:
        return
    read = set(read_fields(want))
    for name in model_fields():
        if name not in read:
            continue
        have, need = getattr(ckpt_cfg, name), getattr(want, name)
        if have != need:
            raise UsageError(f"{path}: checkpoint was trained with preset {ckpt_preset!r} and {name}={have!r}, "
                             f"but {label} expects {name}={need!r}")


def load_model(path: str | os.PathLike, expected_preset: str | LegoConfig | None = None, *, overrides=(),
               map_location: str | torch.device = "cpu"):
    """-> (model in eval mode, LegoConfig). `expected_preset` (a preset name, with optional `--set`
    overrides, or a LegoConfig): the checkpoint must have been trained with the same architecture."""
    from lego.model import build_model

    raw = read_checkpoint(path)
    cfg = checkpoint_config(path, raw)
    check_config(path, cfg, raw.get("preset", "custom"), expected_preset, overrides)
    # never download weights while rebuilding: the checkpoint holds all of them
    model = build_model(LegoConfig.from_dict({**cfg.to_dict(), "pretrained_backbone": False}, source=str(path)))
    state = raw["state_dict"]
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise DataError(f"{path}: checkpoint's state_dict is not a dict of tensors; expected a checkpoint written by "
                        "`python -m lego train`")
    try:
        missing, unexpected = model.load_state_dict(state, strict=False)
    except RuntimeError as err:  # a tensor of another shape than the config builds
        first = next((line.strip() for line in str(err).splitlines() if "size mismatch" in line), str(err)[:200])
        raise DataError(f"{path}: checkpoint weights do not fit its config ({first.rstrip('.')}); expected a "
                        "checkpoint whose config is the one it was trained with") from None
    if missing or unexpected:
        raise DataError(f"{path}: checkpoint weights do not fit its config (missing {missing[:3]}, "
                        f"unexpected {unexpected[:3]}); expected a checkpoint written by this version of lego")
    bad = next((k for k, v in state.items() if v.is_floating_point() and not bool(torch.isfinite(v).all())), None)
    if bad is not None:
        raise DataError(f"{path}: checkpoint weight {bad} holds NaN or infinite values (a diverged training); "
                        "expected finite weights (an earlier checkpoint, or train again with a lower lr)")
    return model.to(map_location).eval(), cfg


def checkpoint_config(path: str | os.PathLike, raw: dict[str, Any]) -> LegoConfig:
    """The LegoConfig a checkpoint (`read_checkpoint`'s dict) was trained with; DataError (naming the file) when it is
    not a valid config: unknown fields, values of the wrong type, values the model cannot be built with."""
    from lego.base.errors import ConfigError

    try:
        return LegoConfig.from_dict(raw["config"], source=f"{path}: checkpoint config")
    except ConfigError as err:
        raise DataError(f"{err}; expected the config `python -m lego train` saved") from None


def checkpoint_info(path: str | os.PathLike) -> dict[str, Any]:
    """Everything but the weights: preset, git commit, config, step (for reports)."""
    raw = read_checkpoint(path)
    return {k: v for k, v in raw.items() if k != "state_dict"}
