"""Image -> tokens: the CNN backbone and the embedding of §3.1 ("Backbone and Embedding").

The stem is ImageNet VGG16 `features[:18]` (through conv4_1: 512 x 28 x 28 for a 224 x 224
input), frozen, or a small CNN for the CPU presets: trained with the model (stem="trained"), or
pretrained once per dataset and frozen (stem="pretrained", see lego.engine.stem). After it:
  -M: conv blocks, flatten, one Linear -> one token per view;
  -S: a 1x1 conv block, square patches, a Linear per patch (+ 2D sin-cos encoding) -> tokens.
Every conv block is conv + BatchNorm + ReLU.
"""

from __future__ import annotations

import os
from pathlib import Path

import torch
from einops import rearrange
from torch import nn

from lego.base.config import LegoConfig
from lego.base.errors import DataError
from lego.model.positional import patch_encoding, patch_tokens


def conv_block(c_in: int, c_out: int, kernel: int, stride: int = 1, padding: int = 0) -> list[nn.Module]:
    return [nn.Conv2d(c_in, c_out, kernel, stride=stride, padding=padding), nn.BatchNorm2d(c_out), nn.ReLU()]


def init_conv_weights(module: nn.Module) -> None:
    """Pix2Vox/LegoFormer initialisation of the trained conv blocks: Kaiming-normal convs, BN = identity."""
    if isinstance(module, nn.Conv2d):
        if module.weight.is_meta:  # shapes only (`meta_model`): a meta normal_ would import torch._dynamo (1.2 s)
            return
        nn.init.kaiming_normal_(module.weight)
        if module.bias is not None:
            nn.init.zeros_(module.bias)
    elif isinstance(module, nn.BatchNorm2d):
        nn.init.ones_(module.weight)
        nn.init.zeros_(module.bias)


def vgg16_weights_location() -> tuple[str, Path]:
    """(url, path): where torchvision's ImageNet VGG16 weights come from, and where the torch hub cache keeps them."""
    import torchvision  # (its import is 0.5 s: only where a VGG16 is asked for)

    url = torchvision.models.VGG16_Weights.IMAGENET1K_V1.url
    return url, Path(torch.hub.get_dir()) / "checkpoints" / os.path.basename(url)


def fetch_vgg16_weights():
    """The path of torchvision's ImageNet VGG16 weights in the torch hub cache, downloaded there first if missing.
    DataError (one line) when they cannot be fetched (offline, a proxy, a truncated download), saying where to
    put the file by hand."""
    url, cached = vgg16_weights_location()
    if cached.is_file():
        return cached
    cached.parent.mkdir(parents=True, exist_ok=True)
    try:
        found = torch.hub.HASH_REGEX.search(cached.name)  # "vgg16-397923af.pth": checked as torchvision checks it
        torch.hub.download_url_to_file(url, str(cached), hash_prefix=found.group(1) if found else None,
                                       progress=False)
    except (OSError, RuntimeError, ValueError) as err:  # urllib's URLError is an OSError
        why = str(getattr(err, "reason", "") or err).strip().splitlines()[0][:160] or type(err).__name__
        raise DataError(f"config field pretrained_backbone=True: torchvision's ImageNet VGG16 weights could not be "
                        f"fetched from {url} ({why}); expected network access, or that file placed as {cached} "
                        "(the torch hub cache, torch.hub.get_dir(); TORCH_HOME moves it), or --set "
                        "pretrained_backbone=false") from None
    return cached


def vgg16_stem(pretrained: bool) -> nn.Sequential:
    """VGG16 features[:18]: conv1_1 ... conv4_1, (3, H, W) -> (512, H/8, W/8).

    pretrained=True uses torchvision's ImageNet weights (downloaded once into the torch hub cache,
    `fetch_vgg16_weights`); pretrained=False builds the same architecture with random weights, e.g. for tests.
    """
    import torchvision

    if pretrained:
        fetch_vgg16_weights()  # one line if they cannot be had; torchvision then reads them from the cache
    weights = torchvision.models.VGG16_Weights.IMAGENET1K_V1 if pretrained else None
    return torchvision.models.vgg16(weights=weights).features[:18]


def cnn_stem(width: int, stages: int) -> tuple[nn.Sequential, int]:
    """A small CNN for CPU presets: `stages` x (3x3 stride-2 conv block, 3x3 conv block).

    (3, H, W) -> (width * 2**(stages-1), H / 2**stages, W / 2**stages).
    """
    layers: list[nn.Module] = []
    c_in = 3
    for s in range(stages):
        c_out = width * 2**s
        layers += conv_block(c_in, c_out, 3, stride=2, padding=1) + conv_block(c_out, c_out, 3, padding=1)
        c_in = c_out
    return nn.Sequential(*layers), c_in


class ViewEmbedding(nn.Module):
    """Images (b, v, 3, H, W) -> tokens (b, v, t, d): t = 1 for -M, t = patches per view for -S."""

    def __init__(self, cfg: LegoConfig):
        super().__init__()
        self.variant = cfg.variant
        if cfg.backbone == "vgg16":
            self.stem = vgg16_stem(cfg.pretrained_backbone)
            c_stem = 512
            self.stem_frozen = cfg.freeze_backbone
            # on a CPU oneDNN runs VGG16's convolutions faster channels-last (benchmarks/bench_official_speed.py)
            self.channels_last = True
            if self.stem_frozen:
                self.stem.requires_grad_(False)
        else:
            self.stem, c_stem = cnn_stem(cfg.cnn_width, cfg.cnn_stages)
            self.stem.apply(init_conv_weights)
            # stem="pretrained": the weights come from lego.engine.stem's pretraining (`load_stem`), frozen like VGG16
            self.stem_frozen = cfg.stem == "pretrained"
            self.channels_last = False  # not measured for the small CPU presets: left as it was
            if self.stem_frozen:
                self.stem.requires_grad_(False)

        if cfg.variant == "m":
            if cfg.backbone == "vgg16":  # the paper's c = 3 blocks: 28 -> 26 -> 24 -pool(3)-> 8 -> 8
                neck = conv_block(c_stem, 512, 3) + conv_block(512, 512, 3) + [nn.MaxPool2d(kernel_size=3)]
                neck += conv_block(512, cfg.m_channels, 1)
            else:
                neck = conv_block(c_stem, cfg.m_channels, 1)
            self.neck = nn.Sequential(*neck)
            self.proj = nn.Linear(cfg.m_channels * cfg.m_feature_side**2, cfg.d_model)
        else:  # "s": c = 1 block, then p x p patches of the feature map
            self.neck = nn.Sequential(*conv_block(c_stem, cfg.s_channels, 1))
            self.patch = cfg.s_patch
            patch_dim = cfg.s_patch**2 * cfg.s_channels
            self.proj = nn.Linear(patch_dim, cfg.d_model) if cfg.s_patch_projection else nn.Identity()
            side = cfg.feature_side // cfg.s_patch
            self.layout = cfg.s_token_layout  # "paper" or the public code's (lego.model.positional.patch_tokens)
            self.register_buffer("pos_2d", patch_encoding(side, cfg.d_model, self.layout), persistent=False)  # (t, d)
        self.neck.apply(init_conv_weights)

    def train(self, mode: bool = True):
        super().train(mode)
        if self.stem_frozen:
            self.stem.eval()  # a frozen backbone never updates its statistics
        return self

    def load_stem(self, state: dict[str, torch.Tensor]) -> None:
        """Load the stem's weights (`self.stem.state_dict()` keys), e.g. lego.engine.stem's pretrained stem.pt."""
        self.stem.load_state_dict(state)

    def stem_features(self, images: torch.Tensor) -> torch.Tensor:
        """Images (b, v, 3, H, W) -> stem features (b, v, c, h, w); no gradient through a frozen stem."""
        b = images.shape[0]
        x = rearrange(images, "b v c h w -> (b v) c h w")
        if self.channels_last and x.device.type == "cpu":
            x = x.contiguous(memory_format=torch.channels_last)
        if self.stem_frozen:
            with torch.no_grad():
                x = self.stem(x)
        else:
            x = self.stem(x)  # (b v, c, h', w')
        return rearrange(x, "(b v) c h w -> b v c h w", b=b)

    def from_features(self, features: torch.Tensor) -> torch.Tensor:
        """Stem features (b, v, c, h, w) -> tokens (b, v, t, d): the neck and the projection.

        Training on cached features (stem="pretrained") and evaluating on images run this same code."""
        b = features.shape[0]
        x = self.neck(rearrange(features, "b v c h w -> (b v) c h w"))
        if self.variant == "m":
            tokens = self.proj(x.flatten(1))[:, None]  # (b v, 1, d)
        else:
            patches = patch_tokens(x, self.patch, self.layout)  # (b v, t, p*p*c)
            tokens = self.proj(patches) + self.pos_2d  # (b v, t, d)
        return rearrange(tokens, "(b v) t d -> b v t d", b=b)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """Images (b, v, 3, H, W) -> tokens (b, v, t, d)."""
        return self.from_features(self.stem_features(images))
