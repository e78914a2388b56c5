"""The training loss (§3.1 "Loss"): mean squared error between the clipped volume and the ground truth.

    L_mse(P, G) = 1/N^3 sum_ijk (P_ijk - G_ijk)^2

averaged over the batch as well. Kept free of Lightning so a notebook can use it with a plain loop.
"""

from __future__ import annotations

import math

import torch

from lego.errors import LegoError


class NonFiniteLossError(LegoError):
    """The training loss became NaN or infinite; the run stops (exit status 1)."""

    exit_code = 1


def mse_loss(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """pred (b, n, n, n) in [0, 1] (after clipping), target (b, n, n, n) in {0, 1} -> scalar mean over b n^3."""
    if pred.shape != target.shape:
        raise ValueError(f"mse_loss: pred {tuple(pred.shape)} and target {tuple(target.shape)} differ in shape")
    return torch.mean((pred - target.to(pred.dtype)) ** 2)


def check_finite(loss: torch.Tensor | float, *, step: int, batch_idx: int, epoch: int | None = None) -> None:
    """Raise NonFiniteLossError naming the value and where (global step, batch of the epoch)."""
    value = float(loss)
    if not math.isfinite(value):
        where = f"global step {step}, batch {batch_idx}" + (f" of epoch {epoch}" if epoch is not None else "")
        raise NonFiniteLossError(f"training loss is {value} at {where}: stopping the run "
                                 "(expected a finite loss; try a lower lr or more warmup_steps)")
