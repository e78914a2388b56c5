"""Convex parts, and the two ways the synthetic dataset turns them into data: ray-cast RGBA
renderings with the 3D-R2N2 camera (`lego.data.camera`) and a binvox-style 32^3 occupancy.

A `Part` is a convex polyhedron kept as half-spaces `normal . x <= offset` (plus its vertices,
for outlines and bounding boxes). Boxes, prisms (cylinders), frusta (cones) and any convex hull
(swept wings, hulls, wedges) are all the same thing here, so one exact renderer serves every
primitive. Per view and part: the part's projected outline is the 2-D convex hull of its
projected vertices, and each pixel's signed distance to it gives the pixel's coverage (the
antialiased alpha; alpha > 0 wherever the part touches the pixel, as in Blender's renderings);
the depth and normal at a pixel come from the front-facing plane its ray crosses last, and a
z-buffer keeps the nearest part.
"""

from __future__ import annotations

import io
import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from PIL import Image
from scipy.spatial import ConvexHull

from lego.data.camera import FOCAL, IMAGE_SIZE, View, extrinsic, voxel_to_world

# Shading: Lambert from a fixed key light above the front-right, a headlight fill, ambient.
KEY_LIGHT = np.array([0.45, 0.80, 0.40]) / np.linalg.norm([0.45, 0.80, 0.40])
AMBIENT, KEY, FILL = 0.30, 0.50, 0.30
FRINGE = 1e3  # depth offset that puts partly covered pixels behind every centre hit
PNG_COMPRESS_LEVEL = 3  # fixed, so the same pixels always give the same bytes


@dataclass(frozen=True)
class Part:
    """A convex polyhedron: planes (k, 4) rows (nx, ny, nz, d) for n . x <= d with unit n,
    vertices (m, 3), colour (3,) in [0, 1]."""

    planes: np.ndarray
    vertices: np.ndarray
    colour: np.ndarray

    def transformed(self, scale: float, shift: np.ndarray) -> "Part":
        """The part under x -> scale * x + shift (scale > 0)."""
        n, d = self.planes[:, :3], self.planes[:, 3]
        planes = np.concatenate([n, (scale * d + n @ shift)[:, None]], axis=1)
        return Part(planes, self.vertices * scale + shift, self.colour)


# ------------------------------------------------------------------ construction


def hull(vertices, colour) -> Part:
    """The convex hull of vertices (m, 3)."""
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    h = ConvexHull(v)
    eq = h.equations  # (f, 4): n . x + c <= 0 inside, n unit, one row per triangle
    planes = np.concatenate([eq[:, :3], -eq[:, 3:]], axis=1)
    # a flat face is split into triangles with (nearly) the same plane: keep one of each
    key = np.round(planes, 6)
    _, first = np.unique(key, axis=0, return_index=True)
    return Part(planes[np.sort(first)], v[h.vertices], np.asarray(colour, dtype=np.float64))


def rotation(axis: str, degrees: float) -> np.ndarray:
    """3x3 rotation about the world axis 'x', 'y' or 'z' (right-handed)."""
    c, s = math.cos(math.radians(degrees)), math.sin(math.radians(degrees))
    i, j = {"x": (1, 2), "y": (2, 0), "z": (0, 1)}[axis]
    m = np.eye(3)
    m[i, i], m[i, j], m[j, i], m[j, j] = c, -s, s, c
    return m


def box(centre, size, colour, rot: np.ndarray | None = None) -> Part:
    """An axis-aligned box of full size (sx, sy, sz) about centre, optionally rotated about it."""
    corners = np.array([[x, y, z] for x in (-.5, .5) for y in (-.5, .5) for z in (-.5, .5)]) * np.asarray(size)
    if rot is not None:
        corners = corners @ np.asarray(rot).T
    return hull(corners + np.asarray(centre, dtype=np.float64), colour)


def _frame(direction: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors perpendicular to direction and to each other."""
    d = direction / np.linalg.norm(direction)
    helper = np.array([0.0, 1.0, 0.0]) if abs(d[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    a = np.cross(d, helper)
    a /= np.linalg.norm(a)
    return a, np.cross(d, a)


def cylinder(p0, p1, r0: float, colour, r1: float | None = None, sides: int = 16,
             squash: float = 1.0) -> Part:
    """A prism/frustum from p0 (radius r0) to p1 (radius r1, default r0); r1 = 0 gives a cone.
    `squash` scales the cross-section along its second axis (elliptic sections)."""
    p0, p1 = np.asarray(p0, dtype=np.float64), np.asarray(p1, dtype=np.float64)
    r1 = r0 if r1 is None else r1
    a, b = _frame(p1 - p0)
    ang = np.arange(sides) * (2 * math.pi / sides)
    ring = np.cos(ang)[:, None] * a + squash * np.sin(ang)[:, None] * b  # (sides, 3)
    pts = [p0 + r0 * ring]
    pts.append(p1 + r1 * ring if r1 > 0 else p1[None])
    return hull(np.concatenate(pts), colour)


def normalise(parts: list[Part]) -> tuple[list[Part], np.ndarray]:
    """Centre the parts' bounding box on the origin and scale its diagonal to 1 (ShapeNet's
    normalisation); returns the moved parts and the box extent (3,)."""
    v = np.concatenate([p.vertices for p in parts])
    lo, hi = v.min(0), v.max(0)
    s = 1.0 / np.linalg.norm(hi - lo)
    shift = -(lo + hi) / 2 * s
    return [p.transformed(s, shift) for p in parts], (hi - lo) * s


# ------------------------------------------------------------------ occupancy


def voxelize(parts: list[Part], n: int, scale: float) -> np.ndarray:
    """Bool grid (n, n, n) indexed [x, y, z] over the cube of side `scale` centred on the origin
    (the ShapeNetVox32 frame, see `lego.data.camera`): a voxel is on when its cube meets a part,
    like binvox's surface voxelisation with the inside filled."""
    grid = np.zeros((n, n, n), dtype=bool)
    h = scale / n / 2  # half a voxel
    for p in parts:
        # index range of the voxels whose cubes can meet the part's bounding box
        lo = np.floor((p.vertices.min(0) + scale / 2) / scale * n).astype(int)
        hi = np.ceil((p.vertices.max(0) + scale / 2) / scale * n).astype(int)
        lo, hi = np.clip(lo, 0, n), np.clip(hi, 0, n)
        if np.any(hi <= lo):
            continue
        axes = [voxel_to_world(np.arange(lo[k], hi[k]), n, scale) for k in range(3)]
        c = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)  # (i, j, k, 3) voxel centres
        nrm, d = p.planes[:, :3], p.planes[:, 3]
        # a cube of half-side h meets n . x <= d iff its centre satisfies n . c <= d + h |n|_1
        lhs = c[..., 0, None] * nrm[:, 0] + c[..., 1, None] * nrm[:, 1] + c[..., 2, None] * nrm[:, 2]  # (i, j, k, f)
        inside = np.all(lhs <= d + h * np.abs(nrm).sum(1), axis=-1)
        grid[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]] |= inside
    return grid


# ------------------------------------------------------------------ images


def render(parts: list[Part], views: list[View], size: int = IMAGE_SIZE) -> np.ndarray:
    """RGBA images (v, size, size, 4) uint8 of the parts seen by each view: transparent
    background (0, 0, 0, 0), Lambert-shaded colours, antialiased edges (alpha = the pixel's
    coverage, estimated from its distance to the part's projected outline)."""
    return np.stack([_render_view(parts, view, size) for view in views])


def _render_view(parts: list[Part], view: View, size: int) -> np.ndarray:
    R, t = extrinsic(view)
    half = size / 2.0
    xs, ys, to_eye = _pixel_geometry(size)
    n_pix = size * size
    alpha = np.zeros(n_pix)
    # z-buffer over flat pixels. A pixel shows its nearest "core" hit (its centre ray hits a
    # part), else its nearest "fringe" part (one that only partly covers it): fringe depths are
    # offset by FRINGE so that any core hit wins.
    depth = np.full(n_pix, np.inf)
    normal = np.zeros((n_pix, 3))
    owner = np.full(n_pix, -1)
    for i, p in enumerate(parts):
        vc = p.vertices @ R.T + t  # (m, 3) camera frame
        if np.any(vc[:, 2] >= -1e-6):
            raise ValueError("a part reaches behind the camera; objects must be normalised (diagonal 1)")
        px = np.stack([FOCAL * vc[:, 0] / -vc[:, 2] + 1.0, 1.0 - FOCAL * vc[:, 1] / -vc[:, 2]], 1) * half
        c0, r0 = np.maximum(np.floor(px.min(0) - 1).astype(int), 0)
        c1, r1 = np.minimum(np.ceil(px.max(0) + 1).astype(int), size)
        if c1 <= c0 or r1 <= r0:
            continue
        dist = _outline_distance(px, np.arange(c0, c1) + 0.5, np.arange(r0, r1) + 0.5)  # (h, w) pixels
        if dist is None:
            continue
        rr, cc = np.nonzero(dist > -0.5)
        if rr.size == 0:
            continue
        cov = np.minimum(dist[rr, cc] + 0.5, 1.0)  # (m,) coverage of each touched pixel
        # depth: the ray enters a convex part through the front-facing plane it crosses last
        n_cam = p.planes[:, :3] @ R.T  # (k, 3)
        d_cam = p.planes[:, 3] + n_cam @ t  # camera at the origin: n' . x <= d'
        front = d_cam < 0
        n_cam, d_cam = n_cam[front], d_cam[front]
        den = xs[c0 + cc][:, None] * n_cam[:, 0] + ys[r0 + rr][:, None] * n_cam[:, 1] - n_cam[:, 2]  # (m, f)
        with np.errstate(divide="ignore", invalid="ignore"):
            tk = np.where(den < 0, d_cam / den, -np.inf)
        k = tk.argmax(1)
        z = tk[np.arange(k.size), k]
        z = np.where(np.isfinite(z), z, -vc[:, 2].min())  # fringe pixel off every face: nearest vertex
        z = np.where(cov >= 0.5, z, z + FRINGE)
        flat = (r0 + rr) * size + (c0 + cc)
        closer = z < depth[flat]
        j = flat[closer]
        depth[j] = z[closer]
        normal[j] = n_cam[k[closer]]
        owner[j] = i
        alpha[flat] = np.maximum(alpha[flat], cov)
    palette = np.array([p.colour for p in parts] + [np.zeros(3)])
    nrm = normal.reshape(size, size, 3)
    col = palette[owner].reshape(size, size, 3)
    alpha = alpha.reshape(size, size)
    # Lambert shading: a key light fixed in the world, a fill light at the camera, ambient
    key = R @ KEY_LIGHT  # in the camera frame
    shade = (AMBIENT + KEY * np.clip(nrm[..., 0] * key[0] + nrm[..., 1] * key[1] + nrm[..., 2] * key[2], 0, None)
             + FILL * np.clip((nrm * to_eye).sum(-1), 0, None))
    out = np.zeros((size, size, 4), dtype=np.uint8)
    covered = alpha > 0
    out[..., :3] = np.where(covered[..., None], np.round(np.clip(col * shade[..., None], 0, 1) * 255), 0)
    out[..., 3] = np.round(alpha * 255)
    out[out[..., 3] == 0] = 0  # fully transparent pixels are (0, 0, 0, 0), as in the real renderings
    return out


@lru_cache(maxsize=4)
def _pixel_geometry(size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Camera-frame ray x of each column (size,), y of each row (size,) (ray z is -1), and the
    unit vector from each pixel's surface point back to the eye (size, size, 3)."""
    half = size / 2.0
    xs = ((np.arange(size) + 0.5) / half - 1.0) / FOCAL
    ys = (1.0 - (np.arange(size) + 0.5) / half) / FOCAL
    ray = np.stack(np.broadcast_arrays(xs[None, :], ys[:, None], -1.0), axis=-1)
    return xs, ys, -ray / np.linalg.norm(ray, axis=-1, keepdims=True)


def _outline_distance(px: np.ndarray, cx: np.ndarray, ry: np.ndarray) -> np.ndarray | None:
    """Signed distance in pixels (h, w), positive inside, from pixel centres (columns cx (w,),
    rows ry (h,)) to the convex outline of the projected points px (m, 2); None if degenerate."""
    try:
        h2 = ConvexHull(px)
    except Exception:  # all points on a line: a part seen exactly edge-on
        return None
    poly = px[h2.vertices]  # counter-clockwise in (col, row)
    edge = np.roll(poly, -1, axis=0) - poly  # (e, 2)
    length = np.linalg.norm(edge, axis=1)
    keep = length > 1e-9
    poly, edge, length = poly[keep], edge[keep], length[keep]
    inward = np.stack([-edge[:, 1], edge[:, 0]], 1) / length[:, None]  # left normal of a ccw edge
    if np.dot(inward[0], px.mean(0) - poly[0]) < 0:
        inward = -inward
    off = -(inward * poly).sum(1)  # (e,)
    dist = cx[None, :, None] * inward[:, 0] + ry[:, None, None] * inward[:, 1] + off  # (h, w, e)
    return dist.min(-1)


def encode_png(rgba: np.ndarray) -> bytes:
    """PNG bytes of one (h, w, 4) uint8 image, written with fixed settings (no metadata)."""
    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(rgba, dtype=np.uint8)).save(buf, format="PNG", compress_level=PNG_COMPRESS_LEVEL)
    return buf.getvalue()
