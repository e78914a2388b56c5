"""F-score: `lego.compute.metrics.fscore` against the public protocol (PyMCubes + Open3D), values and speed.

    .venv/bin/python benchmarks/bench_fscore.py [--shapenet ROOT] [--repeats 2]

The reference is what the public LegoFormer / Pix2Vox++ code runs per sample: pad, PyMCubes at
iso 0, vertices / (N + 1), Open3D `sample_points_uniformly(8192)` on each mesh and
`compute_point_cloud_distance` both ways, F = 2PR / (P + R). It runs in its own virtual
environment, benchmarks/.venv-open3d (created here on first use with pip: open3d, PyMCubes,
numpy), so the package never depends on Open3D. If Open3D cannot be installed, the reference
falls back to a plain per-sample scipy implementation of the same protocol, and the JSON says so
("reference": "scipy-fallback").

The grids: random blobs, boxes and their shifted copies, thin plates and rods, eroded/dilated and
noisy "predictions", furniture-like shapes written and read back with lego.data.binvox, and, with
--shapenet, the real ShapeNetVox32 grids found under ROOT. Sampling noise alone separates two
runs of the reference with different seeds; that floor is reported too ("ref_vs_ref_mean_abs").

Prints one JSON line: pairs, mean/max |ours - reference|, ms per pair for each, the speed-up.
Timings are wall-clock (the speed-up is from these); ours is timed before and after the reference
and averaged. CPU seconds (all threads) are reported too: on a shared machine they move less.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
VENV = HERE / ".venv-open3d"
N_POINTS = 8192
THRESHOLD = 0.01


# ------------------------------------------------------------------------------ reference (Open3D venv)


def _reference_main(npz: str, out: str, repeats: int) -> None:
    """Runs inside .venv-open3d: only numpy, mcubes, open3d here (no torch, no lego)."""
    import mcubes
    import open3d as o3d

    data = np.load(npz)
    preds, gts = data["pred"], data["gt"]

    def to_mesh(grid):
        padded = np.pad(grid, ((1, 1), (1, 1), (1, 1)), "constant")
        verts, tris = mcubes.marching_cubes(padded, 0)
        mesh = o3d.geometry.TriangleMesh()
        mesh.vertices = o3d.utility.Vector3dVector(verts / (padded.shape[0] - 1))
        mesh.triangles = o3d.utility.Vector3iVector(tris)
        return mesh

    def fscore(pred, gt):
        if (gt.sum() == 0) != (pred.sum() == 0):
            return 0.0
        g = to_mesh(gt).sample_points_uniformly(N_POINTS)
        p = to_mesh(pred).sample_points_uniformly(N_POINTS)
        d_gt = np.asarray(g.compute_point_cloud_distance(p))
        d_pr = np.asarray(p.compute_point_cloud_distance(g))
        precision, recall = float(np.mean(d_pr < THRESHOLD)), float(np.mean(d_gt < THRESHOLD))
        return 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0

    runs, times, cpu = [], [], []
    for r in range(repeats):
        o3d.utility.random.seed(r)
        t0, c0 = time.perf_counter(), time.process_time()
        runs.append([fscore(preds[i].astype(np.float32), gts[i].astype(np.float32)) for i in range(len(preds))])
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    Path(out).write_text(json.dumps({"values": runs, "seconds": times, "cpu_seconds": cpu, "open3d": o3d.__version__}))


def _ensure_venv() -> Path | None:
    python = VENV / "bin" / "python"
    if python.exists():
        return python
    try:
        subprocess.run([sys.executable, "-m", "venv", str(VENV)], check=True)
        subprocess.run([str(python), "-m", "pip", "install", "-q", "open3d", "PyMCubes", "numpy"], check=True)
        subprocess.run([str(python), "-c", "import open3d, mcubes"], check=True)
    except (subprocess.CalledProcessError, OSError) as err:
        print(f"bench_fscore: could not install open3d into {VENV} ({err}); using the scipy fallback", file=sys.stderr)
        return None
    return python


def _scipy_reference(preds, gts, repeats):
    """Fallback reference: per-sample PyMCubes mesh, per-triangle numpy sampling, cKDTree."""
    import mcubes
    from scipy.spatial import cKDTree

    def sample(grid, rng):
        padded = np.pad(grid, 1).astype(np.float64)
        verts, tris = mcubes.marching_cubes(padded, 0)
        t = verts[tris] / (padded.shape[0] - 1)
        area = 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)
        idx = rng.choice(len(t), N_POINTS, p=area / area.sum())
        r1, r2 = np.sqrt(rng.random(N_POINTS))[:, None], rng.random(N_POINTS)[:, None]
        return (1 - r1) * t[idx, 0] + r1 * (1 - r2) * t[idx, 1] + r1 * r2 * t[idx, 2]

    runs, times, cpu = [], [], []
    for r in range(repeats):
        rng = np.random.default_rng(1000 + r)
        t0, c0, vals = time.perf_counter(), time.process_time(), []
        for p, g in zip(preds, gts):
            if (p.sum() == 0) != (g.sum() == 0):
                vals.append(0.0)
                continue
            sp, sg = sample(p, rng), sample(g, rng)
            precision = float(np.mean(cKDTree(sg).query(sp)[0] < THRESHOLD))
            recall = float(np.mean(cKDTree(sp).query(sg)[0] < THRESHOLD))
            vals.append(2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0)
        runs.append(vals)
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return {"values": runs, "seconds": times, "cpu_seconds": cpu}


# ------------------------------------------------------------------------------ grids


def _blob(rng, n, sigma, level):
    from scipy.ndimage import gaussian_filter

    field = gaussian_filter(rng.random((n, n, n)), sigma)
    return field > np.quantile(field, level)


def _box(n, lo, hi):
    g = np.zeros((n, n, n), dtype=bool)
    g[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]] = True
    return g


def _table(n, top=2, leg=2):
    g = _box(n, (4, 4, 20), (28, 28, 20 + top))
    for x in (4, 28 - leg):
        for y in (4, 28 - leg):
            g |= _box(n, (x, y, 2), (x + leg, y + leg, 20))
    return g


def _chair(n):
    g = _box(n, (8, 8, 12), (24, 24, 14)) | _box(n, (8, 22, 14), (24, 24, 30))
    for x in (8, 22):
        for y in (8, 22):
            g |= _box(n, (x, y, 2), (x + 2, y + 2, 12))
    return g


def _via_binvox(grid, tmp):
    from lego.data.binvox import read_binvox, write_binvox

    path = Path(tmp) / "shape.binvox"
    write_binvox(path, grid, (0.0, 0.0, 0.0), 1.0)
    return read_binvox(path, expected_dim=grid.shape[0])


def build_pairs(shapenet_root: str | None, seed: int = 0):
    """(names, pred (p, 32, 32, 32) bool, gt (p, 32, 32, 32) bool)."""
    from scipy.ndimage import binary_dilation, binary_erosion

    rng = np.random.default_rng(seed)
    n = 32
    pairs = []
    shapes = {}
    for i, (sigma, level) in enumerate([(2, 0.7), (3, 0.5), (4, 0.8), (1.5, 0.9)]):
        shapes[f"blob{i}"] = _blob(rng, n, sigma, level)
    shapes["box_small"] = _box(n, (12, 12, 12), (20, 20, 20))
    shapes["box_large"] = _box(n, (3, 5, 2), (29, 27, 30))
    shapes["plate"] = _box(n, (4, 4, 15), (28, 28, 16))
    shapes["rod"] = _box(n, (15, 15, 2), (16, 17, 30))
    with tempfile.TemporaryDirectory() as tmp:
        shapes["table"] = _via_binvox(_table(n), tmp)
        shapes["chair"] = _via_binvox(_chair(n), tmp)
    if shapenet_root:
        from lego.data.binvox import read_binvox

        for path in sorted(Path(shapenet_root).rglob("*.binvox")):
            shapes[f"shapenet:{path.parent.name}"] = read_binvox(path, expected_dim=n)
    for name, g in shapes.items():
        pairs.append((f"{name}=same", g, g))
        for axis, shift in [(0, 1), (2, 2)]:
            pairs.append((f"{name}+shift{shift}", np.roll(g, shift, axis), g))
        if g.sum() > 200:
            pairs.append((f"{name}~eroded", binary_erosion(g), g))
        pairs.append((f"{name}~dilated", binary_dilation(g), g))
        flips = rng.random(g.shape) < 0.01
        pairs.append((f"{name}~noisy", g ^ (flips & binary_dilation(g, iterations=2)), g))
    names = list(shapes)
    for a, b in zip(names, names[1:] + names[:1]):
        pairs.append((f"{a}~vs~{b}", shapes[a], shapes[b]))
    pairs.append(("empty~vs~box_small", np.zeros((n, n, n), bool), shapes["box_small"]))
    return [p[0] for p in pairs], np.stack([p[1] for p in pairs]), np.stack([p[2] for p in pairs])


# ------------------------------------------------------------------------------ main


def _time_ours(preds, gts):
    from lego.compute.metrics import fscore

    t0, c0 = time.perf_counter(), time.process_time()
    values = fscore(preds, gts).double().numpy()
    return values, time.perf_counter() - t0, time.process_time() - c0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--shapenet", help="also use every .binvox under this ShapeNetVox32 root")
    parser.add_argument("--repeats", type=int, default=2, help="reference runs (different seeds)")
    parser.add_argument("--reference", nargs=2, metavar=("NPZ", "OUT"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.reference:
        _reference_main(*args.reference, max(args.repeats, 1))
        return 0

    names, preds, gts = build_pairs(args.shapenet)
    _time_ours(preds[:2], gts[:2])  # build the lookup tables outside the timing
    ours, t_before, c_before = _time_ours(preds, gts)
    python = _ensure_venv()
    with tempfile.TemporaryDirectory() as tmp:
        if python is not None:
            npz, out = os.path.join(tmp, "grids.npz"), os.path.join(tmp, "ref.json")
            np.savez(npz, pred=preds, gt=gts)
            subprocess.run([str(python), __file__, "--reference", npz, out, "--repeats", str(args.repeats)], check=True)
            ref = json.loads(Path(out).read_text())
            kind = f"open3d {ref['open3d']}"
        else:
            ref, kind = _scipy_reference(preds, gts, max(args.repeats, 1)), "scipy-fallback"
    ours_again, t_after, c_after = _time_ours(preds, gts)
    assert np.array_equal(ours, ours_again), "fscore is not deterministic"

    values = np.array(ref["values"])  # (repeats, pairs)
    diff = np.abs(ours - values[0])
    worst = int(diff.argmax())
    ms_ours = 1e3 * (t_before + t_after) / 2 / len(names)
    ms_ref = 1e3 * float(np.mean(ref["seconds"])) / len(names)
    result = {
        "bench": "fscore",
        "reference": kind,
        "pairs": len(names),
        "mean_abs_diff": round(float(diff.mean()), 5),
        "max_abs_diff": round(float(diff.max()), 5),
        "worst_pair": names[worst],
        "ref_vs_ref_mean_abs": round(float(np.abs(values[0] - values[1]).mean()), 5) if len(values) > 1 else None,
        "mean_fscore_ours": round(float(ours.mean()), 5),
        "mean_fscore_ref": round(float(values[0].mean()), 5),
        "ms_per_pair_ours": round(ms_ours, 3),
        "ms_per_pair_ref": round(ms_ref, 3),
        "speedup": round(ms_ref / ms_ours, 2),
        "cpu_ms_per_pair_ours": round(1e3 * (c_before + c_after) / 2 / len(names), 3),
        "cpu_ms_per_pair_ref": round(1e3 * float(np.mean(ref["cpu_seconds"])) / len(names), 3),
        "cpu_count": os.cpu_count(),
        "load_avg_1m": round(os.getloadavg()[0], 2),
    }
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
