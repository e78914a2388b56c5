"""Configuration: one flat dataclass, named presets, and `key=value` overrides.

Every field declares its role once, where it is declared (`_f(default, ROLE)`), and every "which
fields matter here" list is derived from those tags:
  model       shapes the network or what its outputs mean: a checkpoint is evaluated only with these equal
  training    changes what training computes (optimiser, steps, data, seed, initialisation, precision)
  hardware    where and how training runs (devices, nodes, strategy, workers); part of a model's identity all
              the same, since it can change the numbers: under DDP the global batch is batch_size x devices x
              num_nodes, each data-loader worker draws its own augmentations, accelerators round differently
  logging     what is logged and validated along the way
  evaluation  test-time settings (the occupancy threshold)
`model_fields()`, `same_model_fields()` (the sweep's model key and the tutorial's run hash) and
`resumable_fields()` (what `train --resume` may change) are the derived lists. A field the code reads only in some
configs says so where it is declared too (`read_when`: e.g. vox_patch only for the patch schemes), and
`read_fields(cfg)` leaves the others out of cfg's identity: a value nothing reads never makes a second model or stem.

Every ablation switch of the paper is a field here (`n_queries`, `scheme`, `share_layers`,
`train_views`, ...); nothing is a copied module. The config is saved in every checkpoint and run
folder, so a model can always be rebuilt from it.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field, fields
from typing import Any, Callable

from lego.base.errors import ConfigError

SCHEMES = ("lego", "naive", "naive_nar", "naive_full")
VARIANTS = ("m", "s")
BACKBONES = ("vgg16", "cnn")
STEMS = ("trained", "pretrained")
LR_SCHEDULES = ("constant", "cosine")
# The values Lightning's Trainer accepts (pytorch-lightning 2.6; tests/test_failure_paths.py compares them with
# Lightning's own lists), so a typo is a one-line error at `info` time rather than a traceback inside `train`.
PRECISIONS = ("32-true", "16-mixed", "bf16-mixed", "16-true", "bf16-true", "64-true", "transformer-engine",
              "transformer-engine-float16", "32", "16", "bf16", "64")
ACCELERATORS = ("auto", "cpu", "gpu", "cuda", "mps", "tpu")
# The paper's shared ablation setup (§4.2, Supp.): LegoFormer-M, 12 queries, trained with 4 views, no sharing.
# Each ablation varies one of these fields (lego.experiments.ablations); the pretrained stem is made for it (lego.engine.stem).
ABLATION_BASE = {"variant": "m", "scheme": "lego", "n_queries": 12, "train_views": 4, "share_layers": False}
STRATEGIES = ("auto", "ddp", "ddp_spawn", "ddp_fork", "ddp_notebook", "ddp_find_unused_parameters_false",
              "ddp_find_unused_parameters_true", "ddp_spawn_find_unused_parameters_false",
              "ddp_spawn_find_unused_parameters_true", "ddp_fork_find_unused_parameters_false",
              "ddp_fork_find_unused_parameters_true", "ddp_notebook_find_unused_parameters_false",
              "ddp_notebook_find_unused_parameters_true", "fsdp", "fsdp_cpu_offload", "deepspeed", "deepspeed_stage_1",
              "deepspeed_stage_2", "deepspeed_stage_2_offload", "deepspeed_stage_3", "deepspeed_stage_3_offload",
              "deepspeed_stage_3_offload_nvme", "single_device", "single_tpu", "single_xla", "xla", "xla_debug")
MAX_SEED = 2**32 - 1  # numpy's (and so Lightning's seed_everything's) upper bound
S_TOKEN_LAYOUTS = ("paper", "public")
EVAL_PIPELINES = ("lego", "public")

# Upper bounds of the size fields: each far above the paper's value (in brackets), and beyond what fits in memory
# once combined with the others; a larger value is a typo, refused in one line instead of an allocation traceback.
MAX_STEPS = 10_000_000  # max_steps and stem_steps: at most this many (the paper's longest training is 160K steps)
UPPER_BOUNDS = {
    "d_model": 8192,  # [768]
    "n_heads": 256,  # [8]
    "d_ff": 65536,  # [4096]
    "n_enc_layers": 128, "n_dec_layers": 128,  # [8]
    "n_queries": 4096,  # [12]
    "n_vox": 256,  # [32]
    "image_size": 2048,  # [224]
    "cnn_width": 2048, "m_channels": 8192, "s_channels": 8192,  # [-, 64, 48]
    "cnn_stages": 10,
    "batch_size": 1 << 20,  # [128]
    "val_views": 1024, "train_views": 1024, "train_views_high": 1025,  # [4 / 8 / 10]; the data has 24
    "num_workers": 1024,
}

MODEL, TRAINING, HARDWARE, LOGGING, EVALUATION = "model", "training", "hardware", "logging", "evaluation"
ROLES = (MODEL, TRAINING, HARDWARE, LOGGING, EVALUATION)


def _f(default: Any, role: str, *, resumable: bool = False, read_when: Callable[["LegoConfig"], bool] | None = None):
    """A config field with its role (see the module docstring); `resumable`: may change on --resume; `read_when`:
    the configs in which any code reads the field (None: every config). tests/test_golden.py checks these by
    recording which fields a training reads."""
    assert role in ROLES, role
    return field(default=default, metadata={"role": role, "resumable": resumable, "read_when": read_when})


def _vgg16(cfg: "LegoConfig") -> bool:
    return cfg.backbone == "vgg16"


def _cnn(cfg: "LegoConfig") -> bool:
    return cfg.backbone == "cnn"


def _variant_m(cfg: "LegoConfig") -> bool:
    return cfg.variant == "m"


def _variant_s(cfg: "LegoConfig") -> bool:
    return cfg.variant == "s"


def _rank1_scheme(cfg: "LegoConfig") -> bool:
    return cfg.scheme == "lego"


def _patch_scheme(cfg: "LegoConfig") -> bool:
    return cfg.scheme in ("naive", "naive_nar")


def _drawn_views(cfg: "LegoConfig") -> bool:
    return cfg.train_views == 0


@dataclass
class LegoConfig:
    # ---------------------------------------------------------------- what is built
    variant: str = _f("m", MODEL)  # "m": one token per view (LegoFormer-M); "s": patches of one view are the tokens (LegoFormer-S)
    scheme: str = _f("lego", MODEL)  # decoding scheme (§3.2): lego | naive | naive_nar | naive_full

    # ---------------------------------------------------------------- backbone (§3.1 "Backbone and Embedding")
    backbone: str = _f("vgg16", MODEL)  # "vgg16": ImageNet VGG16 features[:18] (paper); "cnn": a small CNN trained from scratch (CPU presets)
    pretrained_backbone: bool = _f(False, TRAINING, read_when=_vgg16)  # load torchvision's ImageNet VGG16 weights (downloads once; off in tests, on for real training)
    freeze_backbone: bool = _f(True, TRAINING, read_when=_vgg16)  # the paper freezes VGG16; only the conv blocks after it train (ignored for "cnn", which always trains)
    stem: str = _f("trained", TRAINING)  # "cnn" backbone: "trained" with the model (from scratch); "pretrained": the dataset's
    #   pretrained stem (lego.engine.stem), frozen, and training runs on its cached features: our counterpart of the frozen ImageNet VGG16
    stem_steps: int = _f(2500, TRAINING, read_when=lambda cfg: cfg.stem == "pretrained")  # stem="pretrained": training steps of the one full-model run that pretrains the stem
    image_size: int = _f(224, MODEL)  # input side in pixels (the paper resizes the 128px crop to 224)
    cnn_width: int = _f(32, MODEL, read_when=_cnn)  # "cnn" backbone: channels of the first stage, doubled at every further stage
    cnn_stages: int = _f(3, MODEL, read_when=_cnn)  # "cnn" backbone: stages of conv-BN-ReLU + stride 2; feature map side = image_size / 2**cnn_stages
    m_channels: int = _f(64, MODEL, read_when=_variant_m)  # -M: channels of the last conv block; the flattened map (8x8x64 in the paper) becomes one token
    s_channels: int = _f(48, MODEL, read_when=_variant_s)  # -S: channels of the 1x1 conv block (28x28x48 in the paper)
    s_patch: int = _f(4, MODEL, read_when=_variant_s)  # -S: side of the square feature patch that becomes one token (7x7 = 49 tokens in the paper)
    s_patch_projection: bool = _f(True, MODEL, read_when=_variant_s)  # -S: project each patch with a Linear (paper); False feeds the raw values (public code)
    s_token_layout: str = _f("paper", MODEL, read_when=_variant_s)  # -S: "paper": patch (h, w) flattened (p1 p2 c) gets the 2D encoding of (h, w); "public":
    #   the public code's layout, flattened (c p1 p2) and given the encoding of (w, h) (lego.model.positional.patch_tokens)

    # ---------------------------------------------------------------- transformer (pre-norm, §3.1)
    d_model: int = _f(768, MODEL)  # token width
    n_heads: int = _f(8, MODEL)  # attention heads; must divide d_model
    d_ff: int = _f(4096, MODEL)  # feed-forward width
    dropout: float = _f(0.1, TRAINING)
    n_enc_layers: int = _f(8, MODEL)
    n_dec_layers: int = _f(8, MODEL)
    pre_norm: bool = _f(True, MODEL)  # pre-norm residual blocks (paper) or post-norm (original Transformer)
    share_layers: bool = _f(False, MODEL)  # ALBERT-style sharing: one encoder and one decoder layer, each applied n times (Supp. "Reducing model dimensionality")

    # ---------------------------------------------------------------- decoder queries (§3.1 "Decoding")
    n_queries: int = _f(12, MODEL, read_when=_rank1_scheme)  # learned queries = rank-1 parts (scheme "lego"); the naive schemes fix their own count
    query_init: str = _f("normal", TRAINING)  # "normal": N(0, 1) (paper); "uniform": U[0, 1) (public code)
    decoder_mask: str = _f("no_self", MODEL)  # "no_self": a query may not attend to itself (paper); "none": no mask (public -S code)

    # ---------------------------------------------------------------- output
    n_vox: int = _f(32, MODEL)  # side of the occupancy grid
    vox_patch: int = _f(4, MODEL, read_when=_patch_scheme)  # naive schemes: side of the 3D patch one decoder output predicts (8^3 = 512 patches of 4^3)
    factor_bias_init: float = _f(0.0, TRAINING, read_when=_rank1_scheme)  # scheme "lego": initial bias of FC_{z,y,x}; 0 keeps the reference init, < 0 starts
    #   with small parts (sigmoid(b)^3 each), so fewer voxels start above 1, where the clip passes no gradient
    clip_output: bool = _f(True, MODEL)  # P = min(1, sum of parts): clipping acts as boolean OR (§3.1)
    threshold: float = _f(0.3, EVALUATION)  # occupancy threshold tau at test time (§4.1)
    eval_pipeline: str = _f("lego", EVALUATION)  # test-time protocol: "lego": fixed nested views per object, our resize
    #   (lego.data.transforms); "public": the public eval.py's random views, 128 px crop + bilinear resize, BGR (lego.engine.official)

    # ---------------------------------------------------------------- training (§4.1)
    seed: int = _f(0, TRAINING)
    optimizer: str = _f("adagrad", TRAINING)  # "adagrad" (paper) or "adamw"
    lr: float = _f(0.01, TRAINING)  # learning rate (Adagrad 0.01 in the paper)
    weight_decay: float = _f(0.0, TRAINING, read_when=lambda cfg: cfg.optimizer == "adamw")  # AdamW only
    warmup_steps: int = _f(10_000, TRAINING)  # linear warm-up over this many steps
    lr_schedule: str = _f("constant", TRAINING)  # after warm-up: "constant" (paper, no decay) or "cosine" (decays to 0 at max_steps)
    batch_size: int = _f(128, TRAINING)
    max_steps: int = _f(80_000, TRAINING, resumable=True)  # 80K for -M, 160K for -S in the paper; -1 = no step limit
    max_epochs: int = _f(-1, TRAINING, resumable=True)  # -1 = no epoch limit
    train_views: int = _f(8, TRAINING)  # views per training sample (-M); 0 = a count drawn per batch from [train_views_low, train_views_high)
    train_views_low: int = _f(1, TRAINING, read_when=_drawn_views)
    train_views_high: int = _f(10, TRAINING, read_when=_drawn_views)  # exclusive, as in the paper's [1, 10)
    val_views: int = _f(4, LOGGING)  # views per validation sample (-S always uses 1)
    val_every_steps: int = _f(1000, LOGGING)  # validate every this many training steps
    log_every_steps: int = _f(50, LOGGING)
    num_workers: int = _f(2, HARDWARE)  # DataLoader workers
    ema_decay: float = _f(0.0, TRAINING)  # > 0: keep an exponential moving average of the weights (torch's AveragedModel,
    #   updated after every optimizer step); validation, model.pt and evaluation use the average. 0 = off (paper)
    augment: bool = _f(True, TRAINING)  # the public code's (Pix2Vox's) train-time augmentation: crop, colour jitter, noise, flip, RGB permutation

    # ---------------------------------------------------------------- hardware (passed to Lightning's Trainer)
    accelerator: str = _f("auto", HARDWARE)  # "auto" | "cpu" | "gpu" | ...: Lightning's accelerator
    devices: str = _f("auto", HARDWARE)  # "auto", a count ("4") or a list ("0,1"): devices per node
    num_nodes: int = _f(1, HARDWARE)  # machines; more than 1 needs strategy "ddp" and a launcher (torchrun, SLURM)
    strategy: str = _f("auto", HARDWARE)  # "auto" for one device; "ddp" for several GPUs or nodes
    precision: str = _f("32-true", TRAINING)  # Lightning precision, e.g. "32-true" (paper), "bf16-mixed" (faster on recent GPUs)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)

    @classmethod
    def from_dict(cls, data: dict[str, Any], *, source: str = "config") -> "LegoConfig":
        """Build from a saved dict; unknown keys are an error naming the key and the source."""
        if not isinstance(data, dict):
            raise ConfigError(f"{source}: a {type(data).__name__}, expected a dict of config fields")
        types = {f.name: f.type for f in fields(cls)}
        unknown = sorted(set(data) - set(types))
        if unknown:
            raise ConfigError(f"{source}: unknown config field(s) {', '.join(map(str, unknown))}")
        values = {}
        for key, value in data.items():  # as saved by to_dict: exact types (an int where a float goes is fine)
            expected = types[key]
            if expected == "float" and isinstance(value, int) and not isinstance(value, bool):
                value = float(value)
            if type(value).__name__ != expected:
                raise ConfigError(f"{source}: config field {key}={value!r}: expected a value of type {expected}, "
                                  f"got {type(value).__name__}")
            values[key] = value
        cfg = cls(**values)
        try:
            cfg.validate()
        except ConfigError as err:
            raise ConfigError(f"{source}: {err}") from None
        return cfg

    # ---------------------------------------------------------------- derived sizes
    @property
    def feature_side(self) -> int:
        """Side of the backbone feature map (28 for VGG16 at 224px)."""
        if self.backbone == "vgg16":
            return self.image_size // 8  # three 2x2 max-pools before conv4_1
        return self.image_size // 2**self.cnn_stages

    @property
    def m_feature_side(self) -> int:
        """-M: side of the map that is flattened into one token (8 in the paper)."""
        if self.backbone == "vgg16":
            return (self.feature_side - 4) // 3  # two valid 3x3 convs, then MaxPool(kernel 3): 28 -> 26 -> 24 -> 8
        return self.feature_side

    @property
    def n_patches_3d(self) -> int:
        """Naive schemes: number of 3D patches in the grid (8^3 = 512)."""
        return (self.n_vox // self.vox_patch) ** 3

    @property
    def n_decoder_queries(self) -> int:
        """How many outputs the decoder produces for the configured scheme."""
        return {"lego": self.n_queries, "naive": self.n_patches_3d, "naive_nar": self.n_patches_3d, "naive_full": 1}[
            self.scheme
        ]

    def validate(self) -> "LegoConfig":
        """Raise ConfigError naming the first field whose value cannot work."""

        def bad(name: str, expected: str) -> ConfigError:
            return ConfigError(f"config field {name}={getattr(self, name)!r}: expected {expected}")

        if self.variant not in VARIANTS:
            raise bad("variant", f"one of {', '.join(VARIANTS)}")
        if self.scheme not in SCHEMES:
            raise bad("scheme", f"one of {', '.join(SCHEMES)}")
        if self.backbone not in BACKBONES:
            raise bad("backbone", f"one of {', '.join(BACKBONES)}")
        if self.stem not in STEMS:
            raise bad("stem", f"one of {', '.join(STEMS)}")
        if self.stem == "pretrained" and self.backbone != "cnn":
            raise bad("stem", 'trained with backbone="vgg16" (it has its own frozen ImageNet stem: pretrained_backbone, '
                              'freeze_backbone); "pretrained" needs backbone="cnn"')
        if self.stem_steps < 1:
            raise bad("stem_steps", "a positive step count")
        if self.query_init not in ("normal", "uniform"):
            raise bad("query_init", "normal or uniform")
        if self.optimizer not in ("adagrad", "adamw"):
            raise bad("optimizer", "adagrad or adamw")
        if self.decoder_mask not in ("no_self", "none"):
            raise bad("decoder_mask", "no_self or none")
        if self.s_token_layout not in S_TOKEN_LAYOUTS:
            raise bad("s_token_layout", " or ".join(S_TOKEN_LAYOUTS))
        if self.eval_pipeline not in EVAL_PIPELINES:
            raise bad("eval_pipeline", " or ".join(EVAL_PIPELINES))
        for name in ("d_model", "n_heads", "d_ff", "n_enc_layers", "n_dec_layers", "n_queries", "n_vox", "vox_patch",
                     "image_size", "m_channels", "s_channels", "s_patch", "cnn_width", "batch_size", "val_views"):
            if getattr(self, name) < 1:
                raise bad(name, "a positive integer")
        if self.cnn_stages < 1:
            raise bad("cnn_stages", "a positive integer")
        for name, limit in UPPER_BOUNDS.items():
            if getattr(self, name) > limit:
                raise bad(name, f"at most {limit} (larger would not fit in memory; see lego.base.config.UPPER_BOUNDS)")
        if self.d_model % self.n_heads:
            raise bad("d_model", f"a multiple of n_heads={self.n_heads}")
        if self.d_model % 4:
            raise bad("d_model", "a multiple of 4 (the 2D sin-cos positional encoding splits it in four)")
        if self.n_vox % self.vox_patch:
            raise bad("n_vox", f"a grid divisible into patches of vox_patch={self.vox_patch}")
        if not 0.0 <= self.ema_decay < 1.0:
            raise bad("ema_decay", "a value in [0, 1) (0 = no weight averaging)")
        if not 0.0 <= self.dropout < 1.0:
            raise bad("dropout", "a value in [0, 1)")
        if not 0.0 < self.threshold < 1.0:
            raise bad("threshold", "a value in (0, 1)")
        if self.lr <= 0:
            raise bad("lr", "a positive learning rate")
        if self.warmup_steps < 0:
            raise bad("warmup_steps", "0 or more")
        if self.lr_schedule not in LR_SCHEDULES:
            raise bad("lr_schedule", "one of " + ", ".join(LR_SCHEDULES))
        if self.lr_schedule == "cosine" and self.max_steps <= self.warmup_steps:
            raise bad("max_steps", f"more than warmup_steps={self.warmup_steps} for lr_schedule=cosine")
        if self.backbone == "cnn" and self.image_size % 2**self.cnn_stages:
            raise bad("image_size", f"a multiple of 2**cnn_stages={2 ** self.cnn_stages}")
        if self.backbone == "vgg16" and self.image_size % 8:
            raise bad("image_size", "a multiple of 8 for VGG16")
        if self.backbone == "vgg16" and self.variant == "m" and self.m_feature_side < 1:
            raise bad("image_size", "at least 48 pixels for the -M conv blocks after VGG16")
        if self.variant == "s":
            if self.feature_side % self.s_patch:
                raise bad("s_patch", f"a divisor of the feature map side {self.feature_side}")
            if not self.s_patch_projection and self.s_patch**2 * self.s_channels != self.d_model:
                raise bad("s_patch_projection",
                          f"True, or s_patch^2*s_channels == d_model ({self.s_patch ** 2 * self.s_channels} != {self.d_model})")
        if self.train_views < 0:
            raise bad("train_views", "0 (drawn per batch) or a positive view count")
        if self.train_views == 0 and not 1 <= self.train_views_low < self.train_views_high:
            raise bad("train_views_high", f"greater than train_views_low={self.train_views_low} >= 1")
        self._validate_run_fields(bad)
        return self

    def _validate_run_fields(self, bad) -> None:
        """The numbers of the training loop and the Lightning Trainer's settings (part of `validate`)."""
        for name in ("lr", "weight_decay", "factor_bias_init", "dropout", "threshold", "ema_decay"):
            if not math.isfinite(getattr(self, name)):
                raise bad(name, "a finite number")
        if self.weight_decay < 0:
            raise bad("weight_decay", "0 or more")
        if not 0 <= self.seed <= MAX_SEED:
            raise bad("seed", f"an integer in 0..{MAX_SEED}")
        for name in ("max_steps", "max_epochs"):
            if getattr(self, name) != -1 and getattr(self, name) < 1:
                raise bad(name, "a positive count, or -1 for no limit")
        if self.max_steps == -1 and self.max_epochs == -1:
            raise bad("max_steps", "a step limit, or a max_epochs limit (with both -1 training never stops)")
        for name in ("max_steps", "stem_steps"):
            if getattr(self, name) > MAX_STEPS:
                raise bad(name, f"at most {MAX_STEPS:,} steps (about 60 times the paper's longest training, 160K; a "
                                "larger count would plan a training of years)")
        for name in ("val_every_steps", "log_every_steps", "num_nodes"):
            if getattr(self, name) < 1:
                raise bad(name, "a positive integer")
        if self.num_workers < 0:
            raise bad("num_workers", "0 (load in the main process) or a positive number of worker processes")
        if self.precision not in PRECISIONS:
            raise bad("precision", f"one of Lightning's precisions {', '.join(PRECISIONS)}")
        if self.accelerator not in ACCELERATORS:
            raise bad("accelerator", f"one of {', '.join(ACCELERATORS)}")
        if self.strategy not in STRATEGIES:
            raise bad("strategy", "a Lightning strategy: auto, ddp, ddp_spawn, fsdp, deepspeed, ... "
                                  "(the full list is lego.base.config.STRATEGIES)")
        try:
            device_count(self.devices)
        except ValueError:
            raise bad("devices", 'auto, a device count such as 2, -1 (all) or a list of device ids such as 0,1') from None


def device_count(devices: str) -> int | None:
    """Devices per node that the `devices` field asks for: a count ("4") or a list of ids ("0,1" or "3,");
    None for "auto" and "-1" (all), which Lightning decides at run time. ValueError for anything else."""
    text = str(devices).strip()
    if text in ("auto", "-1"):
        return None
    if text.isdigit() and int(text) >= 1:
        return int(text)
    ids = [part.strip() for part in text.split(",")] if "," in text else []
    ids = ids[:-1] if ids and ids[-1] == "" else ids  # Lightning reads "3," as the list [3]
    if ids and all(part.isdigit() for part in ids) and len(set(ids)) == len(ids):
        return len(ids)
    raise ValueError(devices)


# -------------------------------------------------------------------- what each field is for
def field_role(name: str) -> str:
    """The role of config field `name` (model | training | hardware | logging | evaluation)."""
    return {f.name: f.metadata.get("role") for f in fields(LegoConfig)}[name]


def fields_with_role(*roles: str) -> tuple[str, ...]:
    return tuple(f.name for f in fields(LegoConfig) if f.metadata.get("role") in roles)


def model_fields() -> tuple[str, ...]:
    """Fields a checkpoint must share with the config it is evaluated under (the network's shape)."""
    return fields_with_role(MODEL)


def same_model_fields() -> tuple[str, ...]:
    """Fields that make two trainings "the same model" (everything that can change the trained weights)."""
    return fields_with_role(MODEL, TRAINING, HARDWARE)


def read_fields(cfg: "LegoConfig") -> tuple[str, ...]:
    """The fields some code reads under `cfg`: every field but those whose `read_when` is false for it."""
    return tuple(f.name for f in fields(LegoConfig)
                 if f.metadata.get("read_when") is None or f.metadata["read_when"](cfg))


def model_identity(cfg: "LegoConfig") -> dict[str, Any]:
    """The part of a config that identifies a trained model (the same-model fields cfg's code reads): hash this,
    with the data and lego.compute.versions.TRAINING_VERSION, to key runs."""
    data = cfg.to_dict()
    read = set(read_fields(cfg))
    return {name: data[name] for name in same_model_fields() if name in read}


def resumable_fields() -> tuple[str, ...]:
    """Fields `train --resume` may change: hardware and logging, plus the step/epoch limits."""
    return tuple(f.name for f in fields(LegoConfig)
                 if f.metadata.get("role") in (HARDWARE, LOGGING) or f.metadata.get("resumable"))
