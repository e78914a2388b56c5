"""The paper's metrics: voxel IoU and F-score@1% (§4.1), and our block coverage.

IoU is |P ∩ G| / |P ∪ G| of two boolean grids. Block coverage (`block_coverage`, scheme "lego")
is the share of the predicted occupied voxels that lie inside some part that is itself >= tau.

F-score follows Tatarchenko et al. 2019 ("What do single-view 3D reconstruction networks
learn?") as Pix2Vox++ and the public LegoFormer code evaluate it:

1. pad the binary N^3 grid with one empty voxel on each side and run PyMCubes marching cubes at
   iso-value 0; divide the vertices by (N + 2 - 1) so the surface lies in [0, 1]^3
   (at iso 0 every vertex sits on an *empty* grid point next to an occupied one, so the surface
   is the grid dilated by one voxel: that is the protocol, not a bug);
2. sample 8,192 points uniformly (area-weighted) on each surface;
3. precision = fraction of predicted points within `threshold` (0.01 = 1% of the unit cube) of
   the ground-truth points, recall = fraction of ground-truth points within `threshold` of the
   predicted points, F = 2PR / (P + R), and 0 when P + R = 0.

Two independent samplings make even identical grids score below 1 (how far below depends on
the surface area: denser samples on smaller shapes score higher). That is the protocol.

Speed (benchmarks/bench_fscore.py compares values and time with the public PyMCubes + Open3D
code, which takes ~18-50 ms a pair on the 2-core development machine):
- marching cubes is done by table look-up: each of the 256 corner configurations of a cell is
  triangulated once by PyMCubes itself (so the surface is PyMCubes' surface, triangle for
  triangle, minus its zero-area triangles, which area-weighted sampling never picks), then a grid
  is 8 shifted ORs and a gather;
- points are sampled cell-first (by cell area), then triangle within the cell, never
  materialising the whole mesh;
- the close pairs are found once for both directions with a uniform hash grid of cell size
  2 * threshold (a point's threshold-ball lies in a 2x2x2 block of cells), distances on the
  candidates in float32 and, for the few pairs within rounding of the threshold, in float64, so
  the flags are exactly those of float64 distances; small, densely sampled surfaces (many
  candidates a point) go to two scipy k-d trees instead.

Conventions (documented choices where the public code has none):
- both grids empty: IoU = 1 and F = 1 (a perfect prediction of nothing; the public F-score
  code raises on an empty mesh); exactly one empty: IoU = 0 and F = 0 (as published);
- sampling is seeded per sample from `seed` only, never from global state or the position in
  the batch, so the same pair of grids always scores the same, batched or alone. The predicted
  and the ground-truth surface use different streams, so identical grids are still sampled
  independently, as in the public code.

Note: the public LegoFormer code names the two fractions the other way round (its "precision"
is the fraction of ground-truth points near the prediction); F is symmetric, so F is the same.
"""

from __future__ import annotations

import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor
from functools import lru_cache
from typing import Any

import numpy as np
import torch

from lego.base.errors import UsageError

N_POINTS = 8192  # points sampled on each surface (Tatarchenko et al. 2019)
FSCORE_THRESHOLD = 0.01  # distance threshold: 1% of the unit cube the surface is scaled into
_MAX_PAIRS = 1 << 21  # candidate pairs evaluated at once (bounds memory for large thresholds)
_KDTREE_PAIRS_PER_POINT = 32  # above this many candidates per point the k-d tree is faster (measured)

# corner b of a cell sits at offset (dx, dy, dz) with b = dx + 2 dy + 4 dz
_CORNERS = np.array([[b & 1, (b >> 1) & 1, (b >> 2) & 1] for b in range(8)], dtype=np.int64)  # (8, 3)


# ------------------------------------------------------------------------------------------- input


def _as_bool_batch(x: Any, name: str) -> np.ndarray:
    """(b, N, N, N) boolean numpy array from a torch tensor or numpy array of bools or 0/1 values."""
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    x = np.asarray(x)
    if x.ndim != 4 or not (x.shape[1] == x.shape[2] == x.shape[3]) or x.shape[1] == 0:
        raise UsageError(f"{name}: expected a batch of cubic grids (b, N, N, N), got shape {tuple(x.shape)}")
    if x.dtype == bool:
        return x
    if not np.isin(x, (0, 1)).all():
        raise UsageError(
            f"{name}: expected boolean occupancy (or 0/1 values), got {x.dtype} with other values;"
            " threshold probabilities first, e.g. volume >= cfg.threshold"
        )
    return x.astype(bool)


def _pair(pred: Any, gt: Any) -> tuple[np.ndarray, np.ndarray]:
    p, g = _as_bool_batch(pred, "pred"), _as_bool_batch(gt, "gt")
    if p.shape != g.shape:
        raise UsageError(f"pred and gt: shapes differ, {p.shape} vs {g.shape}; expected the same (b, N, N, N)")
    return p, g


def _device_of(*xs: Any) -> torch.device:
    for x in xs:
        if isinstance(x, torch.Tensor):
            return x.device
    return torch.device("cpu")


# ------------------------------------------------------------------------------------------- IoU


def iou(pred: Any, gt: Any) -> torch.Tensor:
    """Voxel IoU per sample.

    pred, gt: boolean (b, N, N, N), torch or numpy (0/1 numbers are accepted).
    Returns float32 (b,) on pred's device: |P ∩ G| / |P ∪ G|, and 1.0 where both are empty.
    """
    if isinstance(pred, torch.Tensor) and isinstance(gt, torch.Tensor) and pred.dtype == gt.dtype == torch.bool:
        if pred.ndim != 4 or pred.shape != gt.shape:
            raise UsageError(f"pred and gt: expected the same shape (b, N, N, N), got {tuple(pred.shape)} and {tuple(gt.shape)}")
        inter = (pred & gt).flatten(1).sum(1)  # (b,)
        union = (pred | gt).flatten(1).sum(1)  # (b,)
    else:
        p, g = _pair(pred, gt)
        inter = torch.from_numpy((p & g).reshape(len(p), -1).sum(1))  # (b,)
        union = torch.from_numpy((p | g).reshape(len(p), -1).sum(1))  # (b,)
    out = torch.where(union > 0, inter.float() / union.clamp(min=1).float(), torch.ones_like(union, dtype=torch.float32))
    return out.to(_device_of(pred, gt))


# ------------------------------------------------------------------------------------------- block coverage


def block_coverage(z: torch.Tensor, y: torch.Tensor, x: torch.Tensor, threshold: float) -> torch.Tensor:
    """Share of the predicted occupied voxels that lie inside a part which is itself occupied.

    z, y, x: (b, q, n) factors of scheme "lego"; part q is z_q (x) y_q (x) x_q and the volume is
    min(1, sum_q part_q) (§3.1). A voxel is predicted occupied where the volume is >= threshold,
    covered where some part alone is >= threshold there. Returns float32 (b,): covered / predicted,
    NaN where nothing is predicted (the share of an empty set). 1 means every occupied voxel is
    explained by a visible block; near 0, by faint parts that only cross tau together.
    Never materialises (b, q, n, n, n): one part at a time.
    """
    if not (z.ndim == y.ndim == x.ndim == 3 and z.shape[:2] == y.shape[:2] == x.shape[:2]):
        raise UsageError(f"z, y, x: expected factors of shape (b, q, n), got {tuple(z.shape)}, {tuple(y.shape)}, "
                         f"{tuple(x.shape)}")
    z, y, x = z.float(), y.float(), x.float()
    volume = torch.einsum("bqi,bqj,bqk->bijk", z, y, x)  # unclipped: clipping at 1 keeps >= tau (tau < 1)
    strongest = torch.zeros_like(volume)
    for q in range(z.shape[1]):
        part = torch.einsum("bi,bj,bk->bijk", z[:, q], y[:, q], x[:, q])
        strongest = torch.maximum(strongest, part)
    predicted = volume >= threshold
    covered = (predicted & (strongest >= threshold)).flatten(1).sum(1).float()
    n_pred = predicted.flatten(1).sum(1).float()
    return torch.where(n_pred > 0, covered / n_pred.clamp(min=1), torch.full_like(n_pred, float("nan")))


# ------------------------------------------------------------------------------------------- surface


@lru_cache(maxsize=1)
def _cell_tables() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per corner configuration (256): PyMCubes' triangles of one cell at iso 0.

    Returns tri (256, 3, 3, 3) vertex offsets in cell units, count (256,) non-degenerate
    triangles (at most 3), cum0 and cum1 (256,) area of the first one and the first two
    triangles, area (256,) the cell's surface area.
    """
    import mcubes

    tri = np.zeros((256, 3, 3, 3))
    count = np.zeros(256, dtype=np.int64)
    area = np.zeros((256, 3))
    for cfg in range(256):
        cell = np.zeros((2, 2, 2))
        for b, (dx, dy, dz) in enumerate(_CORNERS):
            cell[dx, dy, dz] = (cfg >> b) & 1
        verts, faces = mcubes.marching_cubes(cell, 0)
        if len(faces) == 0:
            continue
        t = verts[faces]  # (k, 3, 3)
        a = 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)  # (k,)
        t, a = t[a > 1e-9], a[a > 1e-9]
        if len(t) > 3:
            raise RuntimeError(f"PyMCubes gave {len(t)} triangles for cell configuration {cfg}, expected at most 3")
        tri[cfg, : len(t)], area[cfg, : len(t)], count[cfg] = t, a, len(t)
    cum = np.cumsum(area, axis=1)
    return tri, count, cum[:, 0].copy(), cum[:, 1].copy(), cum[:, 2].copy()


@lru_cache(maxsize=1)
def _vertex_rows() -> np.ndarray:
    """The triangle table as (9, 256 * 3) rows (vertex 0 xyz, vertex 1 xyz, vertex 2 xyz), column cfg * 3 + slot."""
    return np.ascontiguousarray(_cell_tables()[0].reshape(256 * 3, 9).T)


def _cell_configs(grid: np.ndarray) -> np.ndarray:
    """uint8 corner configuration of every marching-cubes cell of the padded grid (s0+1, s1+1, s2+1)."""
    padded = np.pad(grid.astype(np.uint8), 1)  # one empty voxel on each side
    m0, m1, m2 = (d - 1 for d in padded.shape)
    cfg = np.zeros((m0, m1, m2), dtype=np.uint8)
    for b, (dx, dy, dz) in enumerate(_CORNERS):
        cfg |= padded[dx : dx + m0, dy : dy + m1, dz : dz + m2] << b
    return cfg


def _check_grid(grid: Any) -> np.ndarray:
    grid = np.asarray(grid)
    if grid.ndim != 3 or not (grid.shape[0] == grid.shape[1] == grid.shape[2]) or grid.shape[0] == 0:
        raise UsageError(f"grid: expected a cubic (N, N, N) occupancy grid, got shape {grid.shape}")
    return grid.astype(bool, copy=False)


def _surface_cells(grid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Marching-cubes cells of the padded grid that hold surface, in the padded grid's flat order.

    Returns origins (3, c) int64 (cell index = padded-grid index of its corner 0) and
    configurations (c,) int64. Only the occupied bounding box is scanned (outside it every cell
    is empty): a crop's padding is the full grid's empty neighbourhood, so cell t of the crop is
    cell lo + t of the full padded grid.
    """
    _, count, _, _, _ = _cell_tables()
    axes = [np.flatnonzero(grid.any(axis=tuple(k for k in range(3) if k != i))) for i in range(3)]
    if len(axes[0]) == 0:
        return np.zeros((3, 0), dtype=np.int64), np.zeros(0, dtype=np.int64)
    lo = [int(a[0]) for a in axes]
    hi = [int(a[-1]) + 1 for a in axes]
    cfg = _cell_configs(grid[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]])
    cells = np.flatnonzero(count[cfg])  # (c,) flat indices (in the crop) of cells with a surface
    origin = np.stack(np.unravel_index(cells, cfg.shape)) + np.array(lo)[:, None]  # (3, c)
    return origin, cfg.ravel()[cells].astype(np.int64)


def surface_triangles(grid: np.ndarray) -> np.ndarray:
    """The protocol's surface of one boolean grid (N, N, N) as triangles (t, 3, 3) in [0, 1]^3.

    The same triangles, in the same order, as `mcubes.marching_cubes(np.pad(grid, 1), 0)`
    scaled by 1 / (N + 1), without its zero-area ones. Vertex coordinate k is array axis k.
    """
    grid = _check_grid(grid)
    tri, count, _, _, _ = _cell_tables()
    origin, c = _surface_cells(grid)
    k = count[c]
    rep = np.repeat(np.arange(len(c)), k)  # (t,) cell of each triangle
    slot = np.arange(k.sum()) - np.repeat(np.cumsum(k) - k, k)  # (t,) triangle within its cell
    return (tri[c[rep], slot] + origin[:, rep].T[:, None, :]) / (grid.shape[0] + 1)


def _sample_xyz(grid: np.ndarray, n_points: int, rng: np.random.Generator) -> np.ndarray:
    """sample_surface, as (3, n) coordinate rows, ordered by marching-cubes cell."""
    tri, count, cum0, cum1, cell_area = _cell_tables()
    origin, c = _surface_cells(grid)
    if len(c) == 0:
        return np.zeros((3, 0))
    running = np.cumsum(cell_area[c])  # (c,)
    # sorted uniforms (order statistics from exponential spacings): the same sample as sorting
    # n independent uniforms, and the sorted look-up below is cache-friendly
    spacings = np.cumsum(rng.standard_exponential(n_points + 1))
    u = spacings[:-1] * (running[-1] / spacings[-1])  # (n,) position along the total area
    pick = np.minimum(np.searchsorted(running, u, side="right"), len(c) - 1)  # (n,) cell
    pc = c[pick]
    within = u - (running[pick] - cell_area[pc])  # (n,) position inside the cell's area
    slot = np.minimum((within >= cum0[pc]).astype(np.int64) + (within >= cum1[pc]), count[pc] - 1)  # (n,) triangle
    v = np.take(_vertex_rows(), pc * 3 + slot, axis=1)  # (9, n): vertex 0 xyz, vertex 1 xyz, vertex 2 xyz
    s = np.sqrt(rng.random(n_points))  # (n,)
    r2 = rng.random(n_points)  # (n,)
    w0, w1, w2 = 1 - s, s * (1 - r2), s * r2  # Open3D's barycentric weights
    xyz = w0 * v[0:3] + w1 * v[3:6] + w2 * v[6:9] + origin[:, pick]  # (3, n) in cell units
    return xyz / (grid.shape[0] + 1)


def sample_surface(grid: np.ndarray, n_points: int, rng: np.random.Generator) -> np.ndarray:
    """n_points uniform (area-weighted) samples on the protocol's surface of one grid (N, N, N).

    Returns float64 (n_points, 3) in [0, 1]^3, coordinate k along array axis k; (0, 3) for an
    empty grid. The barycentric weights are Open3D's `sample_points_uniformly`:
    1 - sqrt(r1), sqrt(r1) (1 - r2), sqrt(r1) r2.
    """
    return _sample_xyz(_check_grid(grid), n_points, rng).T.copy()


# ------------------------------------------------------------------------------------------- distances


def _close_flags_xyz(a: np.ndarray, b: np.ndarray, threshold: float) -> tuple[np.ndarray, np.ndarray]:
    """close_flags on (3, n) and (3, k) float64 coordinate rows."""
    n, k = a.shape[1], b.shape[1]
    hit_a, hit_b = np.zeros(n, dtype=bool), np.zeros(k, dtype=bool)
    if n == 0 or k == 0:
        return hit_a, hit_b
    cell = 2.0 * threshold  # the threshold-ball then always lies in a 2x2x2 block of cells
    lo = [int(np.floor(min(a[i].min(), b[i].min()) / cell)) - 1 for i in range(3)]  # one spare cell each side
    d0, d1, d2 = (int(np.floor(max(a[i].max(), b[i].max()) / cell)) - lo[i] + 2 for i in range(3))
    ib = np.floor(b / cell).astype(np.int64)  # (3, k) cell of each b
    key_b = ((ib[0] - lo[0]) * d1 + (ib[1] - lo[1])) * d2 + (ib[2] - lo[2])  # (k,)
    order = np.argsort(key_b, kind="stable")
    bs = np.take(b.astype(np.float32), order, axis=1)  # (3, k) sorted by cell
    starts = np.zeros(d0 * d1 * d2 + 1, dtype=np.int64)  # starts[c] = first sorted b in cell c
    np.cumsum(np.bincount(key_b, minlength=d0 * d1 * d2), out=starts[1:])
    # the ball around p lies in the 2x2x2 block starting at floor(p / cell - 1/2); for each
    # (dx, dy) its two z cells are adjacent keys, so one contiguous range of bs
    ia = np.floor(a / cell - 0.5).astype(np.int64)  # (3, n)
    base = ((ia[0] - lo[0]) * d1 + (ia[1] - lo[1])) * d2 + (ia[2] - lo[2])  # (n,)
    keys = base[:, None] + np.array([0, d2, d1 * d2, d1 * d2 + d2])[None, :]  # (n, 4)
    first = starts[keys]  # (n, 4)
    cnt = starts[keys + 2] - first  # (n, 4) candidates in the two z cells
    per_q = cnt.sum(1)  # (n,) candidates of each point of a
    per_point = np.cumsum(per_q)  # (n,)
    if per_point[-1] > _KDTREE_PAIRS_PER_POINT * n:
        # a small, densely sampled surface: so many candidates that a k-d tree's early exit wins
        return _close_flags_kdtree(a, b, threshold)
    a32 = a.astype(np.float32)
    r2 = threshold * threshold
    # float32 distances decide all but the pairs this close to the threshold (rounding the
    # coordinates to float32 moves a squared distance by < 2 * threshold * |coordinate| * 2e-7)
    scale = max(float(np.abs(a).max()), float(np.abs(b).max()), 1.0)
    margin = 1e-4 * r2 + 1e-6 * threshold * scale
    cuts = np.searchsorted(per_point, np.arange(1, per_point[-1] // _MAX_PAIRS + 1) * _MAX_PAIRS)
    for i0, i1 in zip([0, *cuts], [*cuts, n]):
        cc, ff = cnt[i0:i1].ravel(), first[i0:i1].ravel()  # (m * 4,)
        total = int(cc.sum())
        if total == 0:
            continue
        pos = np.arange(total) + np.repeat(ff - (np.cumsum(cc) - cc), cc)  # (pairs,) index into bs, grouped by point of a
        d = np.repeat(a32[:, i0:i1], per_q[i0:i1], axis=1)  # (3, pairs)
        d -= np.take(bs, pos, axis=1)
        d *= d
        dist2 = d[0] + d[1] + d[2]  # (pairs,) float32
        close = dist2 < r2 - margin
        edge = np.flatnonzero(np.abs(dist2 - r2) <= margin)
        if len(edge):  # decide these in float64, as the protocol does
            qe = np.repeat(np.arange(i0, i1), per_q[i0:i1])[edge]
            close[edge] = ((a[:, qe] - b[:, order[pos[edge]]]) ** 2).sum(0) < r2
        has = per_q[i0:i1] > 0
        seg = (np.cumsum(per_q[i0:i1]) - per_q[i0:i1])[has]  # start of each non-empty group
        hit_a[i0:i1][has] = np.logical_or.reduceat(close, seg)
        hit_b[order[pos[close]]] = True
    return hit_a, hit_b


def _close_flags_kdtree(a: np.ndarray, b: np.ndarray, threshold: float) -> tuple[np.ndarray, np.ndarray]:
    """close_flags on (3, n) and (3, k) coordinate rows with two scipy k-d trees."""
    from scipy.spatial import cKDTree

    pa, pb = a.T, b.T  # (n, 3), (k, 3)
    d_a = cKDTree(pb, balanced_tree=False, compact_nodes=False).query(pa, distance_upper_bound=threshold)[0]  # (n,)
    d_b = cKDTree(pa, balanced_tree=False, compact_nodes=False).query(pb, distance_upper_bound=threshold)[0]  # (k,)
    return d_a < threshold, d_b < threshold


def close_flags(a: np.ndarray, b: np.ndarray, threshold: float) -> tuple[np.ndarray, np.ndarray]:
    """Which points of a (n, 3) have a point of b (k, 3) closer than threshold, and which points
    of b have a point of a closer than threshold: boolean (n,) and (k,). Exact float64
    distances, found in one pass over the candidate pairs of a uniform hash grid.
    """
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    return _close_flags_xyz(a.T.copy(), b.T.copy(), threshold)


def _fscore_from_flags(hit_p: np.ndarray, hit_g: np.ndarray) -> tuple[float, float, float]:
    if len(hit_p) == 0 or len(hit_g) == 0:
        return 0.0, 0.0, 0.0
    precision, recall = float(hit_p.mean()), float(hit_g.mean())
    f = 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
    return f, precision, recall


def fscore_points(pred_pts: np.ndarray, gt_pts: np.ndarray, threshold: float = FSCORE_THRESHOLD) -> tuple[float, float, float]:
    """(F, precision, recall) of point clouds pred (n, 3) and gt (k, 3); all 0 if either is empty.

    precision = fraction of pred points closer than threshold to some gt point; recall the reverse.
    """
    return _fscore_from_flags(*close_flags(pred_pts, gt_pts, threshold))


def _rngs(seed: int) -> tuple[np.random.Generator, np.random.Generator]:
    """Independent streams for the predicted and the ground-truth surface of one sample."""
    return np.random.default_rng([seed, 0]), np.random.default_rng([seed, 1])


def fscore_one(pred: np.ndarray, gt: np.ndarray, threshold: float = FSCORE_THRESHOLD, *, n_points: int = N_POINTS, seed: int = 0) -> float:
    """F-score of one pair of boolean grids (N, N, N) under the protocol above."""
    pred, gt = _check_grid(pred), _check_grid(gt)
    if pred.shape != gt.shape:
        raise UsageError(f"pred and gt: grid shapes differ, {pred.shape} vs {gt.shape}")
    p_any, g_any = bool(pred.any()), bool(gt.any())
    if not p_any and not g_any:
        return 1.0
    if p_any != g_any:
        return 0.0
    rng_p, rng_g = _rngs(seed)
    p, g = _sample_xyz(pred, n_points, rng_p), _sample_xyz(gt, n_points, rng_g)
    return _fscore_from_flags(*_close_flags_xyz(p, g, threshold))[0]


_POOL: ProcessPoolExecutor | None = None


def _fscore_args(args) -> float:
    grid_p, grid_g, threshold, n_points, seed = args
    return fscore_one(grid_p, grid_g, threshold, n_points=n_points, seed=seed)


def _worker_pool() -> ProcessPoolExecutor | None:
    """One forked process per core, created once and reused by every later call (numpy work only).

    Threads do not help here (the sampling and neighbour search are many small numpy calls that hold
    the GIL). None where there is one core or fork is unavailable, and inside daemonic processes."""
    global _POOL
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    if cores < 2 or multiprocessing.current_process().daemon or "fork" not in multiprocessing.get_all_start_methods():
        return None
    if _POOL is None:
        import threading

        from lego.base.workers import init_worker

        # forked by the thread that first submits work; its workers die with that thread (PR_SET_PDEATHSIG,
        # lego.base.workers), so only the main thread, which lives as long as the process, may create the pool
        if threading.current_thread() is not threading.main_thread():
            return None
        _POOL = ProcessPoolExecutor(max_workers=cores, mp_context=multiprocessing.get_context("fork"),
                                    initializer=init_worker, initargs=(os.getpid(),))
    return _POOL


def fscore(pred: Any, gt: Any, threshold: float = FSCORE_THRESHOLD, *, n_points: int = N_POINTS, seed: int = 0) -> torch.Tensor:
    """F-score@threshold per sample (Tatarchenko et al. 2019; threshold 0.01 is the paper's F-score@1%).

    pred, gt: boolean (b, N, N, N), torch or numpy (0/1 numbers are accepted).
    Returns float32 (b,) on pred's device. Every sample is sampled with the same `seed`, so a
    value depends only on its two grids (not on the batch). Runs on the CPU.
    """
    if not threshold > 0:
        raise UsageError(f"fscore: threshold must be > 0, got {threshold}")
    if n_points < 1:
        raise UsageError(f"fscore: n_points must be >= 1, got {n_points}")
    p, g = _pair(pred, gt)
    args = [(p[i], g[i], threshold, n_points, seed) for i in range(len(p))]
    pool = _worker_pool() if len(args) >= 4 else None
    if pool is not None:  # samples are independent and seeded on their own: workers change no value
        chunk = -(-len(args) // pool._max_workers)
        out = list(pool.map(_fscore_args, args, chunksize=chunk))
    else:
        out = [_fscore_args(a) for a in args]
    return torch.tensor(out, dtype=torch.float32, device=_device_of(pred, gt))


def fscore_ceiling(gt: Any, threshold: float = FSCORE_THRESHOLD, *, n_points: int = N_POINTS, seed: int = 0
                   ) -> torch.Tensor:
    """The protocol's ceiling per sample (b,): the F-score of the ground truth (b, N, N, N) against itself, two
    independent samplings of the same surface (module docstring); what a perfect prediction scores."""
    return fscore(gt, gt, threshold, n_points=n_points, seed=seed)
