"""Rank-1 parts of one sample: per-part volumes, the first-k aggregate, and part labels for colouring.

`factors` is the model's output dict {"z", "y", "x"}: tensors or arrays of shape (b, q, n) (the
sample `index` is taken) or (q, n). Volumes come from lego.model.part_volumes / compose_volume.
"""

from __future__ import annotations

import numpy as np
import torch

from lego.model import compose_volume, part_volumes


def _factor_tensors(factors: dict, index: int = 0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """-> z, y, x as float tensors (1, q, n) for sample `index`."""
    missing = [k for k in ("z", "y", "x") if k not in factors]
    if missing:
        raise ValueError(f"factors: missing key(s) {missing}; expected the model's output['factors'] with z, y, x")
    out = []
    for key in ("z", "y", "x"):
        t = torch.as_tensor(factors[key]).detach().float().cpu()
        if t.ndim == 3:
            t = t[index]
        if t.ndim != 2:
            raise ValueError(f"factors[{key!r}] of shape {tuple(factors[key].shape)}: expected (b, q, n) or (q, n)")
        out.append(t.unsqueeze(0))  # (1, q, n)
    return tuple(out)


def n_parts(factors: dict) -> int:
    """Number of queries q in the factors."""
    return _factor_tensors(factors)[0].shape[1]


def part_values(factors: dict, index: int = 0) -> np.ndarray:
    """Each query's rank-1 part z (x) y (x) x, float (q, n, n, n) in [0, 1]."""
    z, y, x = _factor_tensors(factors, index)
    return part_volumes(z, y, x)[0].numpy()  # (q, n, n, n)


def part_grids(factors: dict, threshold: float = 0.3, index: int = 0) -> np.ndarray:
    """Each part thresholded on its own, bool (q, n, n, n)."""
    return part_values(factors, index) >= threshold


def aggregate(factors: dict, k: int | None = None, index: int = 0) -> np.ndarray:
    """The volume of the first k parts, min(1, sum_{q<k} part_q), float (n, n, n); k=None: all parts."""
    z, y, x = _factor_tensors(factors, index)
    q = z.shape[1]
    k = q if k is None else k
    if not 1 <= k <= q:
        raise ValueError(f"k={k}: expected 1 <= k <= {q} (the number of parts)")
    return compose_volume(z[:, :k], y[:, :k], x[:, :k], clip=True)[0].numpy()


def part_labels(factors: dict, k: int | None = None, threshold: float = 0.3, index: int = 0) -> np.ndarray:
    """Which part each occupied voxel of the first-k aggregate belongs to, int (n, n, n); -1 where empty.

    A voxel is occupied where the aggregate >= threshold and belongs to the part contributing most
    there (argmax over the first k parts), so the colours partition the shown object.
    """
    values = part_values(factors, index)  # (q, n, n, n)
    k = values.shape[0] if k is None else k
    occ = aggregate(factors, k, index) >= threshold
    labels = values[:k].argmax(axis=0)
    return np.where(occ, labels, -1)


def factors_from_boxes(boxes, n: int = 32) -> dict:
    """Factors whose rank-1 parts are the given axis-aligned boxes (a box is exactly rank 1).

    boxes: [((a0, a1), (b0, b1), (c0, c1)), ...] half-open index ranges along the grid's three axes.
    Returns {"z", "y", "x"}: float tensors (1, q, n) of 0/1 indicators, the model's factor layout.
    """
    q = len(boxes)
    out = {key: torch.zeros(1, q, n) for key in ("z", "y", "x")}
    for i, box in enumerate(boxes):
        for key, (lo, hi) in zip(("z", "y", "x"), box):
            if not 0 <= lo < hi <= n:
                raise ValueError(f"box {i}: range ({lo}, {hi}) outside 0..{n}")
            out[key][0, i, lo:hi] = 1.0
    return out


def chair_boxes(n: int = 32) -> list:
    """A chair of six boxes (four legs, seat, back) in the data's [x, y(up), z] layout, scaled to n."""
    s = n / 32
    r = lambda a, b: (int(round(a * s)), max(int(round(b * s)), int(round(a * s)) + 1))  # noqa: E731
    legs = [(r(x, x + 3), r(0, 13), r(z, z + 3)) for x in (7, 22) for z in (7, 22)]
    # the back at low x, as in ShapeNet chairs (they face +x)
    return legs + [(r(7, 25), r(13, 16), r(7, 25)), (r(7, 10), r(16, 31), r(7, 25))]
