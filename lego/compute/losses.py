"""The training loss (§3.1 "Loss"): mean squared error between the clipped volume and the ground truth.

    L_mse(P, G) = 1/N^3 sum_ijk (P_ijk - G_ijk)^2

averaged over the batch as well. Kept free of Lightning so a notebook can use it with a plain loop.
"""

from __future__ import annotations

import math

import torch

from lego.base.errors import LegoError


class NonFiniteLossError(LegoError):
    """The training loss became NaN or infinite; the run stops (exit status 1)."""

    exit_code = 1


def mse_loss(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """pred (b, n, n, n) in [0, 1] (after clipping), target (b, n, n, n) in {0, 1} -> scalar mean over b n^3."""
    if pred.shape != target.shape:
        raise ValueError(f"mse_loss: pred {tuple(pred.shape)} and target {tuple(target.shape)} differ in shape")
    return torch.mean((pred - target.to(pred.dtype)) ** 2)


class _ClippedMSE(torch.autograd.Function):
    """mean((min(1, S) - G)^2) of the unclipped sum S, with the gradient of autograd's clamp_max, sub, pow and
    mean in a few passes over the grid instead of about ten (a tenth of a `small` training step)."""

    @staticmethod
    def forward(ctx, volume_sum: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        diff = volume_sum.clamp_max(1.0).sub_(target)  # (b, n, n, n)
        ctx.save_for_backward(diff, volume_sum)
        flat = diff.reshape(-1)
        return torch.dot(flat, flat) / flat.numel()

    @staticmethod
    def backward(ctx, grad: torch.Tensor):
        diff, volume_sum = ctx.saved_tensors
        # clamp_max passes the gradient where S <= 1 (as torch's clamp backward does), none where it clipped
        return (diff * (grad * 2.0 / diff.numel())).masked_fill_(volume_sum > 1.0, 0.0), None


def clipped_mse_loss(volume_sum: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """`mse_loss(volume_sum.clamp_max(1), target)`, value and gradient, from the unclipped sum of parts
    (scheme "lego": the model's output "volume_sum"), computed in fewer passes (`_ClippedMSE`)."""
    if volume_sum.shape != target.shape:
        raise ValueError(f"clipped_mse_loss: volume_sum {tuple(volume_sum.shape)} and target {tuple(target.shape)} "
                         "differ in shape")
    return _ClippedMSE.apply(volume_sum, target.to(volume_sum.dtype))


def check_finite(loss: torch.Tensor | float, *, step: int, batch_idx: int, epoch: int | None = None) -> None:
    """Raise NonFiniteLossError naming the value and where (global step, batch of the epoch)."""
    value = float(loss)
    if not math.isfinite(value):
        where = f"global step {step}, batch {batch_idx}" + (f" of epoch {epoch}" if epoch is not None else "")
        raise NonFiniteLossError(f"training loss is {value} at {where}: stopping the run "
                                 "(expected a finite loss; try a lower lr or more warmup_steps)")
