"""Metrics of two code paths that agree to float rounding, not bit for bit, compared with a tolerance that says why.

Two paths (the CNN on all views at once or on each prefix, on cached stem features or on the images) compute the
same probabilities to float rounding; another CPU (another instruction set, another torch build) rounds their
batched convolutions and matrix products differently. A voxel whose probability lies within rounding of tau can
then fall on the other side, and one such voxel moves its object's IoU by at most 1/|P u G| <= 1/|G| (3e-5 when
the union fills the 32^3 grid, 1e-3 for an object of 1,000 voxels); the mean over N objects moves by 1/N of that.
We allow ALLOWED_VOXELS such voxels per object and view count: a real difference between the paths moves whole
parts. The surface metrics (F-score, block coverage) of an object whose thresholded grid changed change by more
than a voxel's share (the surface is sampled again), so they are compared on the objects whose IoU did not move.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lego.data import list_objects, read_binvox

ALLOWED_VOXELS = 2  # voxels per object and view count that may cross tau between two paths
ROUNDING = 1e-5  # float32 rounding of a metric computed from the same grids by two paths


def truth_sizes(data: str | Path, split: str = "test") -> dict[tuple[str, str], int]:
    """{(taxonomy_id, model_id): occupied voxels of its ground truth |G|} of a split."""
    return {(o.taxonomy_id, o.model_id): int(read_binvox(o.voxel).sum()) for o in list_objects(data, split)}


def rounding_problems(a: list[dict], b: list[dict], sizes: dict[tuple[str, str], int],
                      surface: tuple[str, ...] = ()) -> list[str]:
    """Where two per-object result lists (`evaluate(..., per_object=True)["per_object"]`, the same objects in the
    same order) differ by more than rounding: an IoU by more than ALLOWED_VOXELS / |G|, a `surface` metric by more
    than ROUNDING on an object whose IoU agrees to ROUNDING."""
    out = []
    if [r["model_id"] for r in a] != [r["model_id"] for r in b]:
        return ["the two paths evaluated other objects, or in another order"]
    for ra, rb in zip(a, b):
        size = sizes[(ra["taxonomy_id"], ra["model_id"])]
        allowed = ALLOWED_VOXELS / size
        for k in ra["iou"]:
            d = abs(ra["iou"][k] - rb["iou"][k])
            if d > allowed:
                out.append(f"{ra['model_id']} at {k} views: IoU {ra['iou'][k]} against {rb['iou'][k]} "
                           f"(more than {ALLOWED_VOXELS} voxels of {size})")
            if d > ROUNDING:
                continue  # its grid changed: its surface was sampled again
            for metric in surface:
                x, y = ra[metric][k], rb[metric][k]
                if x is None or y is None:
                    if (x is None) != (y is None):
                        out.append(f"{ra['model_id']} at {k} views: {metric} {x} against {y}")
                elif abs(x - y) > ROUNDING:
                    out.append(f"{ra['model_id']} at {k} views: {metric} {x} against {y} with the same grid")
    return out


def mean_tolerance(sizes: dict[tuple[str, str], int]) -> float:
    """How far a mean IoU over these objects may move by rounding: ALLOWED_VOXELS on every object."""
    return float(np.mean([ALLOWED_VOXELS / n for n in sizes.values()]))
