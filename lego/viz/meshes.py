"""Voxel grids to triangle meshes: exposed faces (blocky, exact) or marching cubes (smooth).

Vertices are in *grid units*: voxel (i, j, k) of an (n, n, n) grid is the cube
[i, i+1] x [j, j+1] x [k, k+1]. `to_world` maps grid units to the display frame used by the
meshcat scenes and the matplotlib renders (Z up, the grid one unit wide).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# A fixed qualitative palette (matplotlib's tab10 + two from tab20): part q gets PALETTE[q % 12].
PALETTE: tuple[str, ...] = (
    "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b",
    "#e377c2", "#7f7f7f", "#bcbd22", "#17becf", "#aec7e8", "#ffbb78",
)
GT_COLOR = "#9aa5b1"  # ground truth: a neutral blue-grey, so predicted parts stand out
PRED_COLOR = "#4c8bd6"  # a prediction without parts

# The data's up axis: ShapeNetVox32 grids read with binvox_rw's convention are [x, y, z], y up.
UP_AXIS = 1
# The three array axes of a grid, as the 3D figures label them: the index, the paper's name of the factor along it
# (z ⊗ y ⊗ x, §3.1) and the world direction of the 3D-R2N2 frame (`lego.data.camera`: the grid is indexed [x, y, z],
# y up, the object's front towards +x). The paper's z runs along world x and its x along world z; only y agrees.
GRID_AXES = ("axis 0: paper z\nworld x (front)", "axis 1: paper y\nworld y (up)", "axis 2: paper x\nworld z")


def hex_to_rgb(color: str | tuple) -> np.ndarray:
    """'#rrggbb' or an (r, g, b) tuple in [0, 1] -> float array (3,) in [0, 1]."""
    if isinstance(color, str):
        s = color.lstrip("#")
        if len(s) != 6:
            raise ValueError(f"colour {color!r}: expected '#rrggbb'")
        return np.array([int(s[i:i + 2], 16) / 255.0 for i in (0, 2, 4)])
    rgb = np.asarray(color, dtype=float)[:3]
    if rgb.shape != (3,) or rgb.min() < 0 or rgb.max() > 1:
        raise ValueError(f"colour {color!r}: expected '#rrggbb' or three floats in [0, 1]")
    return rgb


def part_color(q: int) -> str:
    """The palette colour of query/part q (cycles after 12)."""
    return PALETTE[q % len(PALETTE)]


@dataclass
class QuadMesh:
    """Exposed voxel faces as quads, each split into two triangles.

    vertices  (4F, 3) float32  four corners per quad, not shared, so normals stay flat
    triangles (2F, 3) int64    indices into vertices, counter-clockwise seen from outside
    normals   (F, 3)  int8     outward unit normal of each quad (+-1 on one axis)
    voxels    (F, 3)  int64    index of the occupied voxel each quad belongs to
    """

    vertices: np.ndarray
    triangles: np.ndarray
    normals: np.ndarray
    voxels: np.ndarray

    @property
    def n_faces(self) -> int:
        return len(self.normals)

    def quads(self) -> np.ndarray:
        """(F, 4, 3) corners of each quad."""
        return self.vertices.reshape(-1, 4, 3)

    def select(self, mask: np.ndarray) -> "QuadMesh":
        """The quads where mask (F,) is True, re-indexed."""
        quads = self.quads()[mask]
        f = len(quads)
        base = 4 * np.arange(f)[:, None]
        tri = np.concatenate([base + [0, 1, 2], base + [0, 2, 3]], axis=1).reshape(-1, 3)
        return QuadMesh(quads.reshape(-1, 3), tri, self.normals[mask], self.voxels[mask])


def occupancy(volume, threshold: float = 0.5) -> np.ndarray:
    """Any (n, n, n) array or tensor -> bool (n, n, n); bool input is taken as is, numbers >= threshold."""
    if hasattr(volume, "detach"):
        volume = volume.detach().cpu().numpy()
    volume = np.asarray(volume)
    if volume.ndim != 3:
        raise ValueError(f"voxel grid of shape {volume.shape}: expected (n, n, n)")
    return volume.astype(bool) if volume.dtype == bool else volume >= threshold


def voxel_faces(volume, threshold: float = 0.5) -> QuadMesh:
    """Faces between an occupied and an empty voxel (the grid's outside counts as empty).

    volume (n, n, n) bool or numbers (occupied where >= threshold). Fully vectorised: one
    np.diff per axis over the zero-padded grid, so a 32^3 grid takes about a millisecond.
    """
    occ = occupancy(volume, threshold)
    pad = np.pad(occ, 1).astype(np.int8)  # (n+2, n+2, n+2)
    quads, normals, voxels = [], [], []
    for a in range(3):
        b, c = (a + 1) % 3, (a + 2) % 3  # cyclic, so e_b x e_c = +e_a
        d = np.diff(pad, axis=a)  # (n+1 along a, n+2 elsewhere): +1 empty->full, -1 full->empty
        inner = [slice(1, -1)] * 3
        inner[a] = slice(None)
        d = d[tuple(inner)]  # (n+1 along a, n elsewhere)
        for sign in (-1, +1):  # outward normal -a where d = +1, +a where d = -1
            idx = np.argwhere(d == -sign)  # (F, 3): plane index along a, voxel index elsewhere
            if not len(idx):
                continue
            s, u, v = idx[:, a], idx[:, b], idx[:, c]
            corners = np.zeros((len(idx), 4, 3), dtype=np.float32)
            corners[:, :, a] = s[:, None]
            corners[:, :, b] = u[:, None] + np.array([0, 1, 1, 0])
            corners[:, :, c] = v[:, None] + np.array([0, 0, 1, 1])
            if sign < 0:
                corners = corners[:, ::-1]  # reverse winding: counter-clockwise seen from -a
            vox = idx.copy()
            vox[:, a] = s - 1 if sign > 0 else s  # the occupied side of the face
            n = np.zeros((len(idx), 3), dtype=np.int8)
            n[:, a] = sign
            quads.append(corners)
            normals.append(n)
            voxels.append(vox)
    if not quads:
        return QuadMesh(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int64),
                        np.zeros((0, 3), np.int8), np.zeros((0, 3), np.int64))
    quads = np.concatenate(quads)
    mesh = QuadMesh(quads.reshape(-1, 3), None, np.concatenate(normals), np.concatenate(voxels))
    return mesh.select(np.ones(len(quads), dtype=bool))


def smooth_mesh(volume, threshold: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """Marching-cubes surface at `threshold`: (vertices (V, 3) float32 grid units, triangles (T, 3) int64).

    The grid is zero-padded so surfaces touching the border close; voxel centres sit at i + 0.5,
    matching `voxel_faces`.
    """
    import mcubes

    if hasattr(volume, "detach"):
        volume = volume.detach().cpu().numpy()
    vol = np.asarray(volume, dtype=np.float64)
    if vol.ndim != 3:
        raise ValueError(f"voxel grid of shape {vol.shape}: expected (n, n, n)")
    if vol.dtype == bool or set(np.unique(vol)) <= {0.0, 1.0}:
        vol = mcubes.smooth(np.pad(vol, 1) >= 0.5)  # binary grid: smooth it first, level 0
        level = 0.0
    else:
        vol, level = np.pad(vol, 1), threshold
    verts, tris = mcubes.marching_cubes(vol, level)
    return (verts - 0.5).astype(np.float32), tris.astype(np.int64)


def to_world(points: np.ndarray, n: int, up_axis: int = UP_AXIS, offset=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Grid units (..., 3) -> display frame: Z up, the grid one unit wide, centred horizontally,
    standing on z = 0, shifted by offset. A proper rotation (no mirroring), so windings stay outward.
    """
    p = np.asarray(points, dtype=np.float64) / n
    others = [ax for ax in range(3) if ax != up_axis]
    h0, h1 = p[..., others[0]] - 0.5, p[..., others[1]] - 0.5
    # (X, Y, Z) must be a right-handed image of the grid axes: when (others0, up) are in cyclic order
    # (up_axis 1: X = axis 0, Z = axis 1) the remaining axis must be flipped, Y = -axis 2.
    if (others[0] + 1) % 3 == up_axis:
        world = np.stack([h0, -h1, p[..., up_axis]], axis=-1)
    else:
        world = np.stack([h0, h1, p[..., up_axis]], axis=-1)
    return (world + np.asarray(offset, dtype=np.float64)).astype(np.float32)
