"""Voxel grid -> triangle mesh, and writing meshes (.obj / .glb) for `predict`.

The mesh is the F-score protocol's surface (lego.compute.metrics): the grid padded with one empty voxel
on each side, PyMCubes marching cubes at iso-value 0, vertices divided by (N + 1). So a mesh lies
in [0, 1]^3, vertex coordinate k runs along array axis k, and the surface passes through the
empty grid points next to occupied voxels (one voxel outside the occupied voxels' centres, as
in the protocol). With `voxel_units=True` the same vertices are given in voxel indices instead
(coordinate = array index; the surface then spans [first - 1, last + 1] of the occupied range).

Meshes for the browser viewer (exposed voxel faces) live in lego.viz, not here.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from lego.base import atomic
from lego.base.errors import DataError, UsageError

MESH_FORMATS = (".obj", ".glb")


def _binary(grid: Any, threshold: float | None) -> np.ndarray:
    """(N, N, N) boolean occupancy from a bool / 0-1 grid, or from probabilities with a threshold."""
    try:
        import torch

        if isinstance(grid, torch.Tensor):
            grid = grid.detach().cpu().numpy()
    except ImportError:  # pragma: no cover - torch is a dependency
        pass
    grid = np.asarray(grid)
    if grid.ndim != 3 or not (grid.shape[0] == grid.shape[1] == grid.shape[2]) or grid.shape[0] == 0:
        raise UsageError(f"voxels_to_mesh: expected a cubic (N, N, N) grid, got shape {grid.shape}")
    if threshold is not None:
        return grid >= threshold  # occupied where p >= tau, as the IoU at tau (§4.1)
    if grid.dtype != bool and not np.isin(grid, (0, 1)).all():
        raise UsageError(
            f"voxels_to_mesh: grid of {grid.dtype} holds values other than 0/1; pass threshold= (e.g. cfg.threshold)"
        )
    return grid.astype(bool)


def voxels_to_mesh(grid: Any, threshold: float | None = None, smooth: bool = False, *, voxel_units: bool = False):
    """Triangle mesh of an occupancy grid (N, N, N): bool, 0/1, or probabilities with `threshold`.

    Returns a `trimesh.Trimesh` in the F-score protocol's coordinates ([0, 1]^3, see the module
    docstring), outward-facing, duplicate vertices merged and zero-area faces removed; a solid
    grid gives a watertight mesh. An empty grid gives an empty mesh. `smooth=True` applies a few
    Taubin smoothing steps (keeps the topology, so still watertight; moves the surface slightly,
    so the mesh is then no longer exactly the protocol's). `voxel_units=True` scales to voxel indices.
    """
    import mcubes
    import trimesh

    occ = _binary(grid, threshold)
    n = occ.shape[0]
    if not occ.any():
        return trimesh.Trimesh(vertices=np.zeros((0, 3)), faces=np.zeros((0, 3), dtype=np.int64))
    verts, faces = mcubes.marching_cubes(np.pad(occ, 1).astype(np.float64), 0)  # padded index coordinates
    verts = verts - 1.0 if voxel_units else verts / (n + 1)
    mesh = trimesh.Trimesh(vertices=verts, faces=faces, process=True)  # merges coincident vertices
    mesh.update_faces(mesh.nondegenerate_faces())
    mesh.update_faces(mesh.unique_faces())
    mesh.remove_unreferenced_vertices()
    if mesh.is_volume and mesh.volume < 0:
        mesh.invert()
    if smooth:
        from trimesh.smoothing import filter_taubin

        filter_taubin(mesh, iterations=10)
    return mesh


def export_mesh(mesh, path: str | os.PathLike) -> Path:
    """Write `mesh` (a trimesh.Trimesh) to `path` (.obj or .glb, by suffix) atomically; returns the path.

    The file appears complete or not at all (written beside it, then renamed). An empty mesh
    gives a valid file with no geometry.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in MESH_FORMATS:
        raise UsageError(f"{path}: mesh format {suffix or '(none)'} not supported; expected one of {', '.join(MESH_FORMATS)}")
    data = mesh.export(file_type=suffix[1:])
    if isinstance(data, str):
        data = data.encode("utf-8")
    try:
        atomic.write_bytes(path, data)
    except OSError as err:
        raise DataError(f"{path}: cannot write mesh ({err.strerror})") from None
    return path
