"""The training recipe and the tensor shapes of a preset, read from its config, so the tables cannot drift.

    recipe_table(("small", "paper-m"))   one row per recipe item: our presets (from their configs and the
                                          models they build), the public code, the paper
    architecture_stages(cfg)            the stages of one forward pass with their tensor shapes, traced on
                                          the meta device (no memory, no weights, paper-m included)

The public code's and the paper's values are not config fields; they live here, in PUBLIC and PAPER, once.
"""

from __future__ import annotations

from dataclasses import dataclass

from lego.base.config import LegoConfig
from lego.base.presets import resolve

# The public code's recipe (github.com/faridyagubbayli/LegoFormer, commit c2173cd), read from:
#   legoformer/config/base_config.yaml   lr 1e-2, warmup_steps 10000, batch_size 128, 8 + 8 layers, d_model 768,
#                                        dim_feedforward 4096, dropout 0.1, img 224 (crop 128), max_epochs 10
#                                        (repeat_factor 400: a step count is not written down)
#   legoformer/config/legoformer_m.yaml  n_views 4
#   legoformer/model/base.py             optim.Adagrad, a linear warm-up (LambdaLR), no decay, no weight averaging
#   legoformer/model/backbone.py         VGG16 features[:18] frozen; layer2 ends with MaxPool2d(kernel_size=3)
#   legoformer/model/output.py           nn.Linear factor heads, xavier weights, PyTorch's default bias
#   legoformer/model/legoformer_base.py  learned queries torch.rand (uniform in [0, 1))
PUBLIC = {
    "optimiser": "Adagrad",
    "learning rate": "0.01",
    "warm-up steps": "10,000 (linear)",
    "learning-rate decay": "none",
    "batch size": "128",
    "training steps": "not written down (10 epochs of the train split repeated 400 times)",
    "training views": "4 (legoformer_m.yaml)",
    "weight averaging": "none",
    "factor-bias init": "PyTorch default (uniform, about 0)",
    "train-time augmentation": "yes (colour jitter, noise, random background)",
    "encoder + decoder layers": "8 + 8",
    "width / feed-forward": "768 / 4096",
    "dropout": "0.1",
    "queries": "12",
    "image size": "224 (centre crop 128 of 137, resized)",
    "stem": "VGG16 features[:18], ImageNet, frozen",
    "-M MaxPool kernel": "3 (24x24 -> 8x8)",
}
# The paper (/work/shared/paper/legoformer.tex, section 4.1 and section 3.1)
PAPER = {
    "optimiser": "Adagrad",
    "learning rate": "0.01",
    "warm-up steps": "10K",
    "learning-rate decay": "none",
    "batch size": "128",
    "training steps": "80K (-M), 160K (-S)",
    "training views": "8",
    "weight averaging": "not mentioned",
    "factor-bias init": "not mentioned",
    "train-time augmentation": "not mentioned",
    "encoder + decoder layers": "8 + 8",
    "width / feed-forward": "768 / 4096",
    "dropout": "not mentioned",
    "queries": "12",
    "image size": "224",
    "stem": "VGG16, ImageNet, frozen",
    "-M MaxPool kernel": "2 (and 8x8x64 features; no other layer size, so the 24x24 -> 12x12 a 2 would give is the "
                         "public code's arithmetic)",
}
ITEMS = tuple(PUBLIC)


def _maxpool(cfg: LegoConfig) -> str:
    """The -M neck's MaxPool kernel, read from the model `cfg` builds."""
    import torch

    from lego.model.legoformer import meta_model

    if cfg.variant != "m":
        return "no MaxPool (-S)"
    pools = [m for m in meta_model(cfg).embedding.neck.modules() if isinstance(m, torch.nn.MaxPool2d)]
    if not pools:
        return "no MaxPool (small CNN stem)"
    k = pools[0].kernel_size
    k = k if isinstance(k, int) else k[0]
    return f"{k} (-> {cfg.m_feature_side}x{cfg.m_feature_side})"


def recipe(cfg: LegoConfig) -> dict[str, str]:
    """The recipe items of one config (ITEMS order), each read from a config field or the model it builds."""
    stem = ("VGG16 features[:18], " + ("ImageNet" if cfg.pretrained_backbone else "random unless pretrained_backbone")
            + (", frozen" if cfg.freeze_backbone else ", trained")) if cfg.backbone == "vgg16" else (
        f"small CNN ({cfg.cnn_stages} stages, width {cfg.cnn_width}), "
        + ("pretrained on the train split and frozen" if cfg.stem == "pretrained" else "trained with the model"))
    return {
        "optimiser": {"adagrad": "Adagrad", "adamw": "AdamW", "adam": "Adam", "sgd": "SGD"}.get(cfg.optimizer, cfg.optimizer)
        + (f" (weight decay {cfg.weight_decay:g})" if cfg.weight_decay else ""),
        "learning rate": f"{cfg.lr:g}",
        "warm-up steps": f"{cfg.warmup_steps:,} (linear)",
        "learning-rate decay": "none" if cfg.lr_schedule == "constant" else cfg.lr_schedule,
        "batch size": str(cfg.batch_size),
        "training steps": f"{cfg.max_steps:,}",
        "training views": "1 to 10, drawn" if cfg.train_views == 0 else str(cfg.train_views),
        "weight averaging": f"EMA, decay {cfg.ema_decay:g}" if cfg.ema_decay else "none",
        "factor-bias init": f"{cfg.factor_bias_init:g}" if cfg.factor_bias_init else "PyTorch default (about 0)",
        "train-time augmentation": "yes" if cfg.augment else "no",
        "encoder + decoder layers": f"{cfg.n_enc_layers} + {cfg.n_dec_layers}" + (" (shared)" if cfg.share_layers else ""),
        "width / feed-forward": f"{cfg.d_model} / {cfg.d_ff}",
        "dropout": f"{cfg.dropout:g}",
        "queries": str(cfg.n_queries),
        "image size": str(cfg.image_size),
        "stem": stem,
        "-M MaxPool kernel": _maxpool(cfg),
    }


def recipe_table(presets=("small", "paper-m")):
    """pandas DataFrame: one row per recipe item (ITEMS), a column per preset (from its config), then
    "public code" (PUBLIC) and "paper" (PAPER)."""
    import pandas as pd

    columns = {name: recipe(resolve(name)) for name in presets}
    columns["public code"] = PUBLIC
    columns["paper"] = PAPER
    table = pd.DataFrame(columns)
    table.index.name = "recipe"
    return table.loc[list(ITEMS)]


@dataclass(frozen=True)
class Stage:
    box: str  # the stage, the same for every preset ("encoder")
    detail: str  # what this preset does there ("8 layers")
    shape: tuple[int, ...]  # the tensor's shape for the traced batch
    letters: str  # the shape in the conventions' letters, e.g. "(b, v, 3, 224, 224)"

    @property
    def name(self) -> str:
        return f"{self.box}: {self.detail}" if self.detail else self.box


def architecture_stages(cfg: LegoConfig, batch: int = 2, views: int | None = None) -> list[Stage]:
    """The tensors of one forward pass of `cfg`'s model (images -> stem -> neck -> tokens -> encoder -> decoder ->
    factors -> grid), traced on the meta device with `batch` objects of `views` views (default cfg.train_views,
    4 when it is drawn)."""
    import torch

    from lego.model.legoformer import meta_model

    v = views or cfg.train_views or 4
    model = meta_model(cfg)
    seen: dict[str, tuple[int, ...]] = {}

    def keep(module, args, out) -> None:  # a forward hook that returns None leaves the output alone
        seen.setdefault("decoder", tuple((out[0] if isinstance(out, tuple) else out).shape))

    hook = model.decoder.register_forward_hook(keep)
    s = cfg.image_size
    images = torch.empty(batch, v, 3, s, s, device="meta")
    with torch.no_grad():
        stem = model.embedding.stem_features(images)  # (b, v, c, h, w)
        neck = model.embedding.neck(stem.flatten(0, 1))  # (b v, c', h', w')
        tokens = model.embed_views(images)  # (b, v, t, d)
        memory, _ = model.encoder(tokens.flatten(1, 2))  # (b, v t, d)
        out = model(images)
    hook.remove()
    t = tokens.shape[2]
    frozen = ", frozen" if model.embedding.stem_frozen else ""
    stem_detail = ("VGG16 features[:18]" if cfg.backbone == "vgg16" else f"small CNN, {cfg.cnn_stages} stages") + frozen
    pools = [m for m in model.embedding.neck.modules() if isinstance(m, torch.nn.MaxPool2d)]
    convs = [m for m in model.embedding.neck.modules() if isinstance(m, torch.nn.Conv2d)]
    neck_detail = f"{len(convs)} conv block{'s' if len(convs) > 1 else ''}" + (
        f", MaxPool kernel {pools[0].kernel_size}" if pools else "")
    if cfg.variant == "m":
        token_detail = f"flatten {neck.shape[1]}x{neck.shape[2]}x{neck.shape[3]}, linear: 1 token per view"
    else:
        token_detail = f"{cfg.s_patch}x{cfg.s_patch} patches: {t} tokens per view, + 2D sin-cos"
    stages = [
        Stage("images", f"{s} px", tuple(images.shape), f"(b, v, 3, {s}, {s})"),
        Stage("stem", stem_detail, tuple(stem.shape), f"(b, v, {stem.shape[2]}, {stem.shape[3]}, {stem.shape[4]})"),
        Stage("neck", neck_detail, tuple(neck.shape), f"(b*v, {neck.shape[1]}, {neck.shape[2]}, {neck.shape[3]})"),
        Stage("tokens", token_detail, tuple(tokens.shape), f"(b, v, {t}, {tokens.shape[3]})"),
        Stage("encoder", f"{cfg.n_enc_layers} layers" + (", shared" if cfg.share_layers else "") + ", no mask",
              tuple(memory.shape), f"(b, v*{t}, {memory.shape[2]})" if t > 1 else f"(b, v, {memory.shape[2]})"),
    ]
    if "decoder" in seen:
        stages.append(Stage("decoder", f"{cfg.n_dec_layers} layer{'s' if cfg.n_dec_layers > 1 else ''}, "
                            f"{cfg.n_queries} learned queries", seen["decoder"], f"(b, q, {seen['decoder'][2]})"))
    if "factors" in out:
        z = out["factors"]["z"]
        stages.append(Stage("factors z, y, x", "3 linear heads, sigmoid", tuple(z.shape), f"3 x (b, q, {z.shape[2]})"))
    n = out["volume"].shape[-1]
    stages.append(Stage("grid", "min(1, sum over q of z (x) y (x) x)", tuple(out["volume"].shape), f"(b, {n}, {n}, {n})"))
    return stages


def stages_table(presets=("small", "paper-m")):
    """pandas DataFrame: one row per stage, a column of shapes (in letters) per preset."""
    import pandas as pd

    rows = {}
    for name in presets:
        stages = architecture_stages(resolve(name))
        rows[name] = [f"{st.letters}" for st in stages]
        rows[f"{name} stage"] = [st.name for st in stages]
    length = max(len(v) for v in rows.values())
    return pd.DataFrame({k: v + [""] * (length - len(v)) for k, v in rows.items()})
