"""LegoFormer: views -> tokens -> transformer encoder -> decoder queries -> occupancy grid (§3, Fig. 2)."""

from __future__ import annotations

import torch
from torch import nn

from lego.base.config import LegoConfig
from lego.model.backbone import ViewEmbedding
from lego.model.schemes import build_scheme
from lego.model.transformer import Decoder, Encoder


class LegoFormer(nn.Module):
    """LegoFormer-M (`variant="m"`) or -S (`variant="s"`) with any decoding scheme.

    forward(images (b, v, 3, H, W), target=None, return_attention=False) returns a dict:
      "volume":    (b, n, n, n) occupancy probabilities in [0, 1]
      "factors":   {"z", "y", "x": (b, q, n)} the rank-1 parts (scheme "lego" only);
                   part q is z[:, q] (x) y[:, q] (x) x[:, q]
      "volume_sum": (b, n, n, n) the sum of the parts before the clip (scheme "lego" with clip_output only;
                   the training loss takes it, lego.compute.losses.clipped_mse_loss)
      "patches":   (b, (n/p)^3, p^3) the predicted 3D patches of side p = cfg.vox_patch (naive schemes only)
      "attention": only if return_attention: {"encoder": [(b, h, t, t)] per layer,
                   "decoder_self": [(b, h, q, q)], "decoder_cross": [(b, h, q, t)]}
    `target` (b, n, n, n) is used only by scheme "naive", for teacher forcing.
    -M has no positional encoding, so its output does not depend on the order of the views.
    """

    def __init__(self, cfg: LegoConfig):
        super().__init__()
        cfg.validate()
        self.cfg = cfg
        self.embedding = ViewEmbedding(cfg)
        layer_args = dict(d_model=cfg.d_model, n_heads=cfg.n_heads, d_ff=cfg.d_ff, dropout=cfg.dropout,
                          shared=cfg.share_layers, pre_norm=cfg.pre_norm)
        self.encoder = Encoder(n_layers=cfg.n_enc_layers, **layer_args)
        self.decoder = Decoder(n_layers=cfg.n_dec_layers, **layer_args)
        self.scheme = build_scheme(cfg)

    def embed_views(self, images: torch.Tensor) -> torch.Tensor:
        """(b, v, 3, H, W) -> (b, v, t, d). Views are embedded independently, so tokens of a subset of
        views can be taken from the tokens of all views (evaluation at many view counts)."""
        if images.ndim != 5:
            raise ValueError(f"images: expected shape (b, v, 3, H, W), got {tuple(images.shape)}")
        return self.embedding(images)

    def decode(self, tokens: torch.Tensor, target: torch.Tensor | None = None, return_attention: bool = False,
               for_loss: bool = False) -> dict:
        """tokens (b, v, t, d) from `embed_views` (or a subset of its views) -> the output dict.

        for_loss=True (a training step): scheme "lego" with clip_output leaves out "volume", the clipped grid the
        loss does not read ("volume_sum" is its input), a pass over the grid less; every other output is the same."""
        memory, w_enc = self.encoder(tokens.flatten(1, 2), need_weights=return_attention)  # (b, v t, d)
        out, w_self, w_cross = self.scheme.run(self.decoder, memory, target, return_attention, for_loss=for_loss)
        if return_attention:
            out["attention"] = {"encoder": w_enc, "decoder_self": w_self, "decoder_cross": w_cross}
        return out

    def forward(self, images: torch.Tensor, target: torch.Tensor | None = None, return_attention: bool = False):
        return self.decode(self.embed_views(images), target, return_attention)


def count_parameters(model: nn.Module) -> tuple[int, int]:
    """(total, trainable); a shared layer is counted once (`parameters()` de-duplicates)."""
    params = list(model.parameters())
    return sum(p.numel() for p in params), sum(p.numel() for p in params if p.requires_grad)


def meta_model(cfg: LegoConfig) -> LegoFormer:
    """The model of `cfg` on the meta device: its shapes and parameter counts, with no memory allocated and no
    weights downloaded (pretrained_backbone is ignored), e.g. for `python -m lego info`."""
    import dataclasses

    with torch.device("meta"):
        model = LegoFormer(dataclasses.replace(cfg, pretrained_backbone=False))
    return model.to("meta")  # the fixed tables made on the CPU (positional.sincos_1d, the masks) too


def weight_bytes(cfg: LegoConfig) -> int:
    """Bytes the parameters and buffers of `cfg`'s model take (counted on the meta device)."""
    model = meta_model(cfg)
    tensors = [*model.parameters(), *model.buffers()]
    return sum(t.numel() * t.element_size() for t in tensors)


def _available_memory() -> int | None:
    try:
        import psutil
    except ImportError:
        return None
    return int(psutil.virtual_memory().available)


def check_fits_memory(cfg: LegoConfig) -> None:
    """ConfigError (one line) when the weights of `cfg`'s model alone would not fit in this machine's free memory.
    Checked on the meta device, since an allocation that large may instead be granted and then end the process
    (the kernel's out-of-memory killer) when its pages are touched."""
    need, free = weight_bytes(cfg), _available_memory()
    if free is not None and need > free:
        from lego.base.errors import ConfigError

        sizes = ", ".join(f"{k}={getattr(cfg, k)}" for k in ("d_model", "d_ff", "n_enc_layers", "n_dec_layers",
                                                                 "n_queries", "image_size"))
        raise ConfigError(f"config ({sizes}): the model's weights take {need / 2**30:.1f} GiB, more than the "
                          f"{free / 2**30:.1f} GiB of free memory; expected smaller sizes")


def build_model(cfg: LegoConfig) -> LegoFormer:
    """The model of `cfg` (ConfigError, one line, when its weights would not fit in memory: `check_fits_memory`)."""
    check_fits_memory(cfg)
    return LegoFormer(cfg)
