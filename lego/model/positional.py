"""Fixed sin-cos positional encodings (Vaswani et al.; 2D version as in Parmar et al., §3.1)."""

import math

import torch
from einops import rearrange


def sincos_1d(length: int, d_model: int) -> torch.Tensor:
    """(length, d_model): even channels sin(pos * w_k), odd channels cos(pos * w_k)."""
    if d_model % 2:
        raise ValueError(f"sin-cos encoding needs an even width, got d_model={d_model}")
    cpu = torch.device("cpu")  # a fixed table, made on the CPU even under `meta_model`'s meta device (whose exp and
    # sin would import torch._dynamo: 1.2 s of every job); the module's .to() moves it with the weights
    position = torch.arange(length, dtype=torch.float32, device=cpu)[:, None]  # (t, 1)
    freq = torch.exp(torch.arange(0, d_model, 2, dtype=torch.float32, device=cpu) * -(math.log(10000.0) / d_model))  # (d/2,)
    enc = torch.zeros(length, d_model, device=cpu)
    enc[:, 0::2] = torch.sin(position * freq)
    enc[:, 1::2] = torch.cos(position * freq)
    return enc


def sincos_2d(height: int, width: int, d_model: int) -> torch.Tensor:
    """(height * width, d_model) in row-major (h w) order.

    The first half of the channels encodes the column (x), the second half the row (y),
    each as a 1D sin-cos encoding of width d_model / 2.
    """
    if d_model % 4:
        raise ValueError(f"2D sin-cos encoding needs a width divisible by 4, got d_model={d_model}")
    half = d_model // 2
    enc_x = sincos_1d(width, half)  # (w, d/2)
    enc_y = sincos_1d(height, half)  # (h, d/2)
    enc = torch.cat(
        [enc_x[None, :, :].expand(height, width, half), enc_y[:, None, :].expand(height, width, half)], dim=-1
    )  # (h, w, d)
    return enc.reshape(height * width, d_model)


def patch_tokens(features: torch.Tensor, patch: int, layout: str = "paper") -> torch.Tensor:
    """-S: feature map (n, c, H, W) -> patch tokens (n, t, p*p*c), patches in row-major (h w) order.

    layout "paper": each p x p patch flattened (p1 p2 c); "public": flattened channel-first (c p1 p2),
    as the public code's `split_features` does (its tokens run column by column, w outer and h inner;
    we keep row-major order and move the encoding instead, see `patch_encoding`; attention over the
    memory does not depend on the order of its tokens).
    """
    pattern = "n (h w) (p1 p2 c)" if layout == "paper" else "n (h w) (c p1 p2)"
    return rearrange(features, f"n c (h p1) (w p2) -> {pattern}", p1=patch, p2=patch)


def patch_encoding(side: int, d_model: int, layout: str = "paper") -> torch.Tensor:
    """-S: 2D sin-cos encoding (t, d) of the side x side patches in row-major order.

    "paper": patch (h, w) gets the encoding of (h, w) (first half: its column, second half: its row).
    "public": patch (h, w) gets the encoding of (row w, column h): the public code adds the row-major
    encoding (computed for 8x8, cropped to 7x7: the same values) to tokens it laid out column-major.
    """
    enc = sincos_2d(side, side, d_model)  # (h w, d)
    if layout == "public":
        enc = rearrange(enc, "(h w) d -> (w h) d", h=side)
    return enc
