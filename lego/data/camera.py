"""The 3D-R2N2 camera convention: one `rendering_metadata.txt` line -> a camera that projects
world points to pixels, and a ShapeNetVox32 grid -> world coordinates.

This module is the single definition of the convention; the synthetic renderer
(`lego.data.render`) and `python -m lego data silhouette-check` both use it.

World frame: ShapeNet's normalised object frame (bounding box centred at the origin, box
diagonal 1), axes (x, y, z) with y up and the object's front towards +x. A ShapeNetVox32 grid
read with `lego.data.binvox.read_binvox` is indexed [x, y, z] in this same frame.

Camera (found by projecting the two real fixture objects onto their real renderings; it is the
one PyTorch3D's R2N2 loader and meshrcnn encode): the camera sits at distance
`distance_ratio * MAX_CAMERA_DISTANCE` from the origin at the given azimuth (about +y, 0 deg =
on the +x axis, the object's front) and elevation (above the x-z plane), looks at the origin,
and is an OpenGL-style pinhole (x right, y up, looking down -z). Its focal length is Blender's
default 35 mm lens on a 32 mm sensor, `FOCAL = 35 / 16` in normalised image units (a horizontal
field of view of 49.1 deg). The metadata's fov column says 25 but the real renderings were not
made with it: with a 25 deg field of view the projected voxels are twice the size of the
rendered objects (IoU ~0.28 on the fixtures, against ~0.9 with FOCAL). The in-plane rotation
column is always 0 in the real data; it is applied as a roll about the viewing axis.

Voxels: ShapeNetVox32's header `scale` is the side of the grid's cube, which is centred on the
object (the header's `translate` is the object's bounding-box minimum, -extent/2 per axis), so
voxel [i, j, k] has centre ((i, j, k) + 0.5) / n * scale - scale / 2.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np

from lego.base.errors import DataError

MAX_CAMERA_DISTANCE = 1.75  # 3D-R2N2: camera distance = distance_ratio * 1.75
FOCAL = 35.0 / 16.0  # Blender's default 35 mm lens over half its 32 mm sensor
IMAGE_SIZE = 137  # pixels

# The ranges 3D-R2N2 drew its cameras from (and so do we)
AZIMUTH_RANGE = (0.0, 360.0)
ELEVATION_RANGE = (25.0, 30.0)
DISTANCE_RATIO_RANGE = (0.65, 0.95)
METADATA_FOV = 25  # the value written in the fov column (see the module docstring)


@dataclass(frozen=True)
class View:
    """One line of rendering_metadata.txt: angles in degrees, distance as a ratio of 1.75."""

    azimuth: float
    elevation: float
    in_plane: float = 0.0
    distance_ratio: float = 0.8
    fov: float = METADATA_FOV

    @property
    def distance(self) -> float:
        return self.distance_ratio * MAX_CAMERA_DISTANCE


# ------------------------------------------------------------------ metadata text


def _fmt(x: float) -> str:
    """Python 2 `str(float)` (12 significant digits), which wrote the real files; integers bare."""
    return str(int(x)) if float(x).is_integer() else f"{x:.12g}"


def format_metadata(views: list[View]) -> str:
    """The text of rendering_metadata.txt: one line per view, 5 columns, trailing newline."""
    return "".join(
        f"{_fmt(v.azimuth)} {_fmt(v.elevation)} {_fmt(v.in_plane)} {_fmt(v.distance_ratio)} {_fmt(v.fov)}\n"
        for v in views)


def parse_metadata(text: str, path: str = "rendering_metadata.txt") -> list[View]:
    """Views of a rendering_metadata.txt text; DataError naming the line on anything malformed."""
    views = []
    for lineno, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        fields = line.split()
        if len(fields) != 5:
            raise DataError(f"{path}:{lineno}: {len(fields)} columns, expected 5 "
                            "(azimuth elevation in-plane distance-ratio fov)")
        try:
            views.append(View(*(float(f) for f in fields)))
        except ValueError:
            raise DataError(f"{path}:{lineno}: non-numeric value in {line.strip()!r}") from None
    return views


def read_metadata(path: str | os.PathLike) -> list[View]:
    path = str(path)
    try:
        with open(path, encoding="ascii", errors="replace") as f:
            text = f.read()
    except OSError as err:
        raise DataError(f"{path}: cannot read camera metadata ({err.strerror})") from None
    return parse_metadata(text, path)


def sample_views(rng: np.random.Generator, n: int = 24) -> list[View]:
    """n cameras drawn like 3D-R2N2's: azimuth U[0,360), elevation U[25,30], in-plane 0,
    distance ratio U[0.65,0.95], fov column 25."""
    az = rng.uniform(*AZIMUTH_RANGE, n)
    el = rng.uniform(*ELEVATION_RANGE, n)
    dr = rng.uniform(*DISTANCE_RATIO_RANGE, n)
    # round-trip through the text format so that what we render is exactly what we write
    return parse_metadata(format_metadata([View(float(a), float(e), 0.0, float(d)) for a, e, d in zip(az, el, dr)]))


# ------------------------------------------------------------------ geometry


def extrinsic(view: View) -> tuple[np.ndarray, np.ndarray]:
    """World -> camera rotation R (3, 3) and translation t (3,): x_cam = R @ x_world + t."""
    az, el = math.radians(view.azimuth), math.radians(view.elevation)
    ca, sa, ce, se = math.cos(az), math.sin(az), math.cos(el), math.sin(el)
    back = np.array([ca * ce, se, sa * ce])  # unit vector origin -> camera (camera z axis)
    right = np.array([sa, 0.0, -ca])  # camera x axis, horizontal
    up = np.cross(back, right)  # camera y axis
    R = np.stack([right, up, back])  # rows: camera axes in world coordinates
    if view.in_plane:
        r = math.radians(view.in_plane)
        roll = np.array([[math.cos(r), -math.sin(r), 0.0], [math.sin(r), math.cos(r), 0.0], [0.0, 0.0, 1.0]])
        R = roll @ R
    t = np.array([0.0, 0.0, -view.distance])
    return R, t


def camera_centre(view: View) -> np.ndarray:
    """(3,) camera position in world coordinates."""
    R, t = extrinsic(view)
    return -R.T @ t


def project(points: np.ndarray, view: View, size: int = IMAGE_SIZE) -> tuple[np.ndarray, np.ndarray]:
    """World points (n, 3) -> pixel coordinates (n, 2) as continuous (column, row), pixel (c, r)
    covering [c, c+1) x [r, r+1), and depth (n,) along the viewing axis (> 0 in front)."""
    R, t = extrinsic(view)
    cam = points @ R.T + t  # (n, 3)
    depth = -cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = FOCAL * cam[:, 0] / depth
        v = FOCAL * cam[:, 1] / depth
    half = size / 2.0
    return np.stack([(u + 1.0) * half, (1.0 - v) * half], axis=1), depth


def voxel_to_world(index: np.ndarray, n: int, scale: float) -> np.ndarray:
    """Voxel indices (..., 3) of an n^3 ShapeNetVox32-style grid (fractional allowed; integer =
    voxel centre) -> world coordinates (..., 3)."""
    return (np.asarray(index, dtype=np.float64) + 0.5) / n * scale - scale / 2.0


def voxel_shape_points(grid: np.ndarray, scale: float, samples: int = 5) -> np.ndarray:
    """World points (m, 3) densely covering the shape through the occupied voxels' centres.

    The shape is the union of the segments between 6-adjacent occupied centres and the squares
    of 4 co-planar adjacent ones (its silhouette equals that of the filled cells too). Binvox
    marks every voxel the surface touches, so whole voxel cubes overstate an object by about
    half a voxel on each side; this centre shape does not, and a one-voxel-thick wing stays a
    thin plate. `samples` points per cell edge.
    """
    g = np.asarray(grid, dtype=bool)
    n = g.shape[0]
    # voxels with an empty 6-neighbour; cells made only of inner voxels lie inside the shape
    # and cannot change its silhouette, so they are skipped
    pad = np.pad(g, 1)
    inner = g.copy()
    for ax in range(3):
        for step in (-1, 1):
            inner &= np.roll(pad, step, axis=ax)[1:-1, 1:-1, 1:-1]
    edge = g & ~inner
    t = np.linspace(0.0, 1.0, samples)
    eye = np.eye(3)
    out = [np.argwhere(edge).astype(np.float64)]  # isolated voxels still project to a point
    for ax in range(3):
        lo, hi = [slice(None)] * 3, [slice(None)] * 3
        lo[ax], hi[ax] = slice(0, -1), slice(1, None)
        seg = np.argwhere(g[tuple(lo)] & g[tuple(hi)] & (edge[tuple(lo)] | edge[tuple(hi)])).astype(np.float64)
        out.append((seg[:, None, :] + t[None, :, None] * eye[ax]).reshape(-1, 3))
    for a, b in ((0, 1), (0, 2), (1, 2)):
        def shifted(arr, da, db):
            s = [slice(None)] * 3
            s[a], s[b] = slice(da, n - 1 + da), slice(db, n - 1 + db)
            return arr[tuple(s)]
        corners = [(0, 0), (1, 0), (0, 1), (1, 1)]
        full = np.logical_and.reduce([shifted(g, *c) for c in corners])
        touches_edge = np.logical_or.reduce([shifted(edge, *c) for c in corners])
        sq = np.argwhere(full & touches_edge).astype(np.float64)
        ts = t[:-1]  # the far edges belong to the neighbouring square or to a segment
        uv = (ts[:, None, None] * eye[a] + ts[None, :, None] * eye[b]).reshape(-1, 3)
        out.append((sq[:, None, :] + uv[None]).reshape(-1, 3))
    return voxel_to_world(np.concatenate(out), n, scale)


def silhouette(points: np.ndarray, view: View, size: int = IMAGE_SIZE) -> np.ndarray:
    """Bool mask (size, size) of the pixels that world points (n, 3) fall into (the same
    projection as `project`, written lean: it runs on ~10^5 points per view)."""
    R, t = extrinsic(view)
    x, y, z = (np.asarray(points[:, i], dtype=np.float32) for i in range(3))
    R = R.astype(np.float32)
    # (n, 3) @ (3, 3) through numpy's matmul is slow for a 3-wide inner dimension: spell it out
    cx, cy, cz = (R[i, 0] * x + R[i, 1] * y + R[i, 2] * z for i in range(3))
    depth = np.float32(-t[2]) - cz  # t = (0, 0, -distance)
    half = np.float32(size / 2.0)
    scale = np.float32(FOCAL) * half / depth
    col = np.floor(cx * scale + half).astype(np.int64)
    row = np.floor(half - cy * scale).astype(np.int64)
    ok = (depth > 0) & (col >= 0) & (col < size) & (row >= 0) & (row < size)
    mask = np.zeros(size * size, dtype=bool)
    mask[row[ok] * size + col[ok]] = True
    return mask.reshape(size, size)
