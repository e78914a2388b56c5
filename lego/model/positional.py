"""Fixed sin-cos positional encodings (Vaswani et al.; 2D version as in Parmar et al., §3.1)."""

import math

import torch


def sincos_1d(length: int, d_model: int) -> torch.Tensor:
    """(length, d_model): even channels sin(pos * w_k), odd channels cos(pos * w_k)."""
    if d_model % 2:
        raise ValueError(f"sin-cos encoding needs an even width, got d_model={d_model}")
    position = torch.arange(length, dtype=torch.float32)[:, None]  # (t, 1)
    freq = torch.exp(torch.arange(0, d_model, 2, dtype=torch.float32) * -(math.log(10000.0) / d_model))  # (d/2,)
    enc = torch.zeros(length, d_model)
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
