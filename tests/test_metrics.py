"""IoU and the F-score protocol on hand-made grids: values, agreement with a direct implementation,
determinism, per-sample independence, conventions and input handling."""

import os

import data_fixtures
import mcubes
import numpy as np
import pytest
import torch
from scipy.ndimage import binary_dilation, gaussian_filter
from scipy.spatial import cKDTree
from scipy.spatial.distance import cdist

from lego.base.errors import UsageError
from lego.compute.metrics import close_flags, fscore, fscore_points, iou, sample_surface, surface_triangles

N = 32


def box(lo, hi, n=N):
    return data_fixtures.box(lo, hi, n)


SMALL = box((12, 12, 12), (18, 18, 18))  # small surface: dense samples, F of identical grids near 1
FAR = box((1, 1, 1), (5, 5, 5))  # no voxel within several voxels of SMALL


def blob(seed, n=N):
    field = gaussian_filter(np.random.default_rng(seed).random((n, n, n)), 2.5)
    return field > np.quantile(field, 0.8)


# ------------------------------------------------------------------------------------------- IoU


def test_iou_hand_made_values():
    a = box((0, 0, 0), (4, 4, 4))  # 64 voxels
    b = box((2, 0, 0), (6, 4, 4))  # 64 voxels, 32 shared
    got = iou(np.stack([a, a, a, FAR & ~FAR]), np.stack([a, b, SMALL, FAR & ~FAR]))
    torch.testing.assert_close(got, torch.tensor([1.0, 32 / 96, 0.0, 1.0]))  # last: both empty -> 1


def test_iou_one_empty_is_zero_and_dtype_shape():
    empty = np.zeros((1, N, N, N), dtype=bool)
    got = iou(empty, SMALL[None])
    assert got.dtype == torch.float32 and got.shape == (1,) and got.item() == 0.0


def test_iou_torch_numpy_and_01_inputs_agree():
    p, g = np.stack([blob(0), blob(1)]), np.stack([blob(1), blob(1)])
    ref = iou(p, g)
    torch.testing.assert_close(iou(torch.from_numpy(p), torch.from_numpy(g)), ref)
    torch.testing.assert_close(iou(torch.from_numpy(p).float(), g.astype(np.uint8)), ref)
    inter, union = (p & g).sum((1, 2, 3)), (p | g).sum((1, 2, 3))
    torch.testing.assert_close(ref, torch.tensor(inter / union, dtype=torch.float32))


def test_probabilities_and_bad_shapes_are_rejected():
    with pytest.raises(UsageError, match="threshold"):
        iou(torch.rand(1, 4, 4, 4), torch.zeros(1, 4, 4, 4, dtype=torch.bool))
    with pytest.raises(UsageError, match="shape"):
        iou(np.zeros((1, 4, 4, 4), bool), np.zeros((1, 5, 5, 5), bool))
    with pytest.raises(UsageError, match=r"\(b, N, N, N\)"):
        fscore(np.zeros((4, 4, 4), bool), np.zeros((4, 4, 4), bool))


# ------------------------------------------------------------------------------------------- F-score values


def test_fscore_identical_shift_disjoint_ordering():
    shifted = np.roll(SMALL, 1, axis=0)
    f_same, f_shift, f_far = fscore(np.stack([SMALL, shifted, FAR]), np.stack([SMALL, SMALL, SMALL])).tolist()
    assert 0.9 < f_same <= 1.0  # two independent samplings: close to, not necessarily, 1
    assert f_far == 0.0
    assert 0.0 < f_shift < f_same
    assert iou(shifted[None], SMALL[None]).item() == pytest.approx(30 / 42)


def test_empty_grids():
    empty = np.zeros((N, N, N), dtype=bool)
    got = fscore(np.stack([empty, SMALL, empty]), np.stack([SMALL, empty, empty]))
    assert got.tolist() == [0.0, 0.0, 1.0]  # one empty -> 0 (as published); both empty -> 1 (documented)


def _direct_surface(grid):
    """The protocol as written: PyMCubes on the padded grid at iso 0, vertices / (N + 2 - 1)."""
    padded = np.pad(grid, 1).astype(np.float64)
    verts, faces = mcubes.marching_cubes(padded, 0)
    return verts[faces] / (padded.shape[0] - 1)  # (t, 3, 3)


def _direct_fscore(pred, gt, rng, n_points=8192, th=0.01):
    """A plain per-triangle implementation: area-weighted choice, barycentric sampling, k-d trees."""

    def sample(t):
        area = 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)
        idx = rng.choice(len(t), n_points, p=area / area.sum())
        r1, r2 = np.sqrt(rng.random((n_points, 1))), rng.random((n_points, 1))
        return (1 - r1) * t[idx, 0] + r1 * (1 - r2) * t[idx, 1] + r1 * r2 * t[idx, 2]

    sp, sg = sample(_direct_surface(pred)), sample(_direct_surface(gt))
    precision = np.mean(cKDTree(sg).query(sp)[0] < th)
    recall = np.mean(cKDTree(sp).query(sg)[0] < th)
    return 2 * precision * recall / (precision + recall) if precision + recall else 0.0


def test_surface_is_pymcubes_surface():
    for grid in (SMALL, blob(3)):
        direct = _direct_surface(grid)
        area = 0.5 * np.linalg.norm(np.cross(direct[:, 1] - direct[:, 0], direct[:, 2] - direct[:, 0]), axis=1)
        np.testing.assert_allclose(surface_triangles(grid), direct[area > 1e-12])  # same triangles, same order


def test_fscore_matches_direct_protocol_on_average():
    pairs = [
        (np.roll(SMALL, 1, axis=0), SMALL),
        (np.roll(blob(4), 2, axis=2), blob(4)),
        (binary_dilation(SMALL), SMALL),  # surfaces a voxel apart: F ~ 0 in both
        (blob(5), blob(5)),
        (blob(6) | SMALL, blob(6)),
    ]
    rng = np.random.default_rng(123)
    ours = fscore(np.stack([p for p, _ in pairs]), np.stack([g for _, g in pairs])).numpy()
    direct = np.array([_direct_fscore(p, g, rng) for p, g in pairs])
    assert np.abs(ours - direct).mean() < 0.01, (ours, direct)
    assert np.abs(ours - direct).max() < 0.03, (ours, direct)


def test_fscore_points_exact_on_the_same_samples():
    rng = np.random.default_rng(7)
    a = sample_surface(np.roll(SMALL, 1, axis=1), 1500, rng)
    b = sample_surface(SMALL, 1700, rng)
    d = cdist(a, b)  # brute force on the very same points
    precision, recall = np.mean(d.min(1) < 0.01), np.mean(d.min(0) < 0.01)
    f, p, r = fscore_points(a, b)
    assert (p, r) == (precision, recall)
    assert f == pytest.approx(2 * precision * recall / (precision + recall))


@pytest.mark.parametrize("spread, offset", [(1.0, 0.0), (0.02, 0.0), (1.0, -300.0)])  # 0.02: dense, the k-d tree path
def test_close_flags_brute_force(spread, offset):
    rng = np.random.default_rng(11)
    a, b = rng.random((2000, 3)) * spread + offset, rng.random((2500, 3)) * spread + offset
    for th in (0.01, 0.05):
        d = cdist(a, b)
        hit_a, hit_b = close_flags(a, b, th)
        np.testing.assert_array_equal(hit_a, d.min(1) < th)
        np.testing.assert_array_equal(hit_b, d.min(0) < th)


def test_sample_surface_on_surface_and_in_unit_cube():
    pts = sample_surface(SMALL, 4000, np.random.default_rng(0))
    assert pts.shape == (4000, 3) and pts.dtype == np.float64
    # the protocol's surface of voxels [12, 18) runs through the empty neighbours 11 and 18,
    # i.e. padded indices 12 and 19, divided by (N + 1)
    lo, hi = 12 / (N + 1), 19 / (N + 1)
    assert pts.min() >= lo - 1e-12 and pts.max() <= hi + 1e-12
    inside = np.all((pts > lo + 1.01 / (N + 1)) & (pts < hi - 1.01 / (N + 1)), axis=1)
    assert not inside.any()  # nothing in the interior
    assert sample_surface(np.zeros((N, N, N), bool), 10, np.random.default_rng(0)).shape == (0, 3)


# ------------------------------------------------------------------------------------------- determinism and batching


def test_fscore_deterministic_and_seeded():
    p, g = np.stack([np.roll(SMALL, 1, axis=2)]), np.stack([SMALL])
    first, second = fscore(p, g), fscore(p, g)
    assert torch.equal(first, second)
    np.random.seed(0)  # global state must not matter
    torch.manual_seed(0)
    assert torch.equal(fscore(p, g), first)
    others = {fscore(p, g, seed=s).item() for s in range(1, 5)}
    assert len(others - {first.item()}) >= 1  # the seed does drive the sampling


def test_fscore_batch_equals_one_by_one_in_any_order():
    preds = np.stack([np.roll(SMALL, 1, axis=0), blob(8), SMALL])
    gts = np.stack([SMALL, blob(9), SMALL])
    batch = fscore(preds, gts)
    singles = torch.cat([fscore(preds[i : i + 1], gts[i : i + 1]) for i in range(3)])
    assert torch.equal(batch, singles)
    order = [2, 0, 1]
    assert torch.equal(fscore(preds[order], gts[order]), batch[order])


def test_fscore_inputs_and_output_types():
    p, g = np.stack([SMALL, blob(2)]), np.stack([np.roll(SMALL, 1, 0), blob(2)])
    ref = fscore(p, g)
    assert ref.dtype == torch.float32 and ref.shape == (2,)
    assert torch.equal(fscore(torch.from_numpy(p), torch.from_numpy(g)), ref)
    assert torch.equal(fscore(torch.from_numpy(p).float(), g.astype(np.float64)), ref)
    assert ((ref >= 0) & (ref <= 1)).all()
    with pytest.raises(UsageError, match="threshold"):
        fscore(p, g, threshold=0.0)


def _interrupt(signum, frame):
    raise KeyboardInterrupt


def test_the_fscore_pool_workers_end_on_sigterm_whatever_their_parent_installed(monkeypatch):
    # forked from a process whose SIGTERM raises KeyboardInterrupt (a sweep's, or a kernel's that ran one),
    # a worker would be interrupted at random points by the pool's terminate() instead of ending
    import signal

    from lego.compute import metrics

    monkeypatch.setattr(metrics, "_POOL", None)
    if len(os.sched_getaffinity(0)) < 2:
        pytest.skip("one core: the F-score runs in this process")
    previous = signal.signal(signal.SIGTERM, _interrupt)
    try:
        pool = metrics._worker_pool()
        seen = pool.submit(signal.getsignal, signal.SIGTERM)  # the workers are forked here, on the first call
        assert seen.result(timeout=60) == signal.SIG_DFL
    finally:
        signal.signal(signal.SIGTERM, previous)
        pool.shutdown()
