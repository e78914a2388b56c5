"""voxels_to_mesh: watertight, in the F-score protocol's coordinates; export_mesh round trips."""

import data_fixtures
import numpy as np
import pytest
import trimesh

from lego.base.errors import UsageError
from lego.compute.mesh import export_mesh, voxels_to_mesh
from lego.compute.metrics import surface_triangles

N = 16


def box(lo, hi, n=N):
    return data_fixtures.box(lo, hi, n)


BOX = box((3, 4, 5), (9, 12, 11))


def test_solid_box_is_watertight_and_outward():
    mesh = voxels_to_mesh(BOX)
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.volume > 0


def test_bounds_follow_the_protocol_normalisation():
    mesh = voxels_to_mesh(BOX)
    # padded marching cubes at iso 0 passes through the empty neighbours: [lo - 1, hi] in voxel
    # indices, i.e. [lo, hi + 1] in padded indices, divided by (N + 2 - 1)
    np.testing.assert_allclose(mesh.bounds, [[3 / 17, 4 / 17, 5 / 17], [10 / 17, 13 / 17, 12 / 17]])
    tri = surface_triangles(BOX).reshape(-1, 3)
    np.testing.assert_allclose(mesh.bounds, [tri.min(0), tri.max(0)])  # the F-score surface
    area = 0.5 * np.linalg.norm(np.cross(*(surface_triangles(BOX)[:, k] - surface_triangles(BOX)[:, 0] for k in (1, 2))), axis=1)
    assert mesh.area == pytest.approx(area.sum())
    voxel = voxels_to_mesh(BOX, voxel_units=True)
    np.testing.assert_allclose(voxel.bounds, [[2, 3, 4], [9, 12, 11]])


def test_threshold_and_inputs():
    probs = np.where(BOX, 0.8, 0.1)
    assert np.allclose(voxels_to_mesh(probs, threshold=0.3).vertices, voxels_to_mesh(BOX).vertices)
    assert np.allclose(voxels_to_mesh(BOX.astype(np.float32)).vertices, voxels_to_mesh(BOX).vertices)
    with pytest.raises(UsageError, match="threshold"):
        voxels_to_mesh(probs)
    with pytest.raises(UsageError, match=r"\(N, N, N\)"):
        voxels_to_mesh(np.zeros((4, 4, 5), bool))


def test_smooth_keeps_a_closed_surface_near_the_original():
    rough, smooth = voxels_to_mesh(BOX), voxels_to_mesh(BOX, smooth=True)
    assert smooth.is_watertight
    assert not np.allclose(smooth.vertices, rough.vertices)
    assert np.abs(smooth.bounds - rough.bounds).max() < 1 / 17


def test_empty_grid_gives_an_empty_mesh(tmp_path):
    mesh = voxels_to_mesh(np.zeros((N, N, N), bool))
    assert len(mesh.faces) == 0
    assert export_mesh(mesh, tmp_path / "empty.obj").exists()


@pytest.mark.parametrize("suffix", [".obj", ".glb"])
def test_export_round_trip(tmp_path, suffix):
    mesh = voxels_to_mesh(BOX | box((10, 10, 10), (14, 14, 14)))
    path = export_mesh(mesh, tmp_path / "out" / f"shape{suffix}")
    loaded = trimesh.load(path, force="mesh")
    assert len(loaded.faces) == len(mesh.faces)
    np.testing.assert_allclose(loaded.bounds, mesh.bounds, atol=1e-6)
    assert loaded.area == pytest.approx(mesh.area, rel=1e-5)
    assert sorted(p.name for p in path.parent.iterdir()) == [path.name]  # no temporary file left


def test_export_rejects_unknown_format(tmp_path):
    with pytest.raises(UsageError, match=r"\.ply"):
        export_mesh(voxels_to_mesh(BOX), tmp_path / "shape.ply")
