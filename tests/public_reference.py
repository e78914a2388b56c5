"""The public LegoFormer's token-level computation, written from its description (not its code):
the sin-cos encodings and the -S token layout. Shared by tests/test_official.py and
benchmarks/bench_official_speed.py, the two independent references of the public model."""

from __future__ import annotations

import itertools
import math

import torch


def sincos_1d_ref(d: int, length: int) -> torch.Tensor:
    pe = torch.zeros(length, d)
    pos = torch.arange(length).float()[:, None]
    div = torch.exp(torch.arange(0, d, 2).float() * -(math.log(10000.0) / d))
    pe[:, 0::2], pe[:, 1::2] = torch.sin(pos * div), torch.cos(pos * div)
    return pe


def sincos_2d_ref(d: int, height: int, width: int) -> torch.Tensor:
    """(d, height, width): first half of the channels encodes the width position, second half the height."""
    pe = torch.zeros(d, height, width)
    half = d // 2
    div = torch.exp(torch.arange(0.0, half, 2) * -(math.log(10000.0) / half))
    pw, ph = torch.arange(0.0, width)[:, None], torch.arange(0.0, height)[:, None]
    pe[0:half:2] = torch.sin(pw * div).T[:, None, :].repeat(1, height, 1)
    pe[1:half:2] = torch.cos(pw * div).T[:, None, :].repeat(1, height, 1)
    pe[half::2] = torch.sin(ph * div).T[:, :, None].repeat(1, 1, width)
    pe[half + 1::2] = torch.cos(ph * div).T[:, :, None].repeat(1, 1, width)
    return pe


def public_patches(features: torch.Tensor) -> torch.Tensor:
    """(b, c, H, W) -> (b, t, c*16): split along the width into 4-wide strips, each along the height
    into 4x4 patches, chained strip by strip (width outer, height inner), each flattened (c, h, w)."""
    strips = features.split(4, -1)
    patches = list(itertools.chain.from_iterable(s.split(4, -2) for s in strips))
    return torch.stack([p.flatten(1) for p in patches], 1)


def public_s_tokens(features: torch.Tensor, d: int) -> torch.Tensor:
    side = features.shape[-1] // 4
    pe = sincos_2d_ref(d, side + 1, side + 1)[:, :side, :side]  # computed for 8x8, cropped to 7x7
    pe = pe.permute(1, 2, 0).reshape(side * side, d)  # row-major (h w) d
    return public_patches(features) + pe
