"""Read and write `.binvox` occupancy grids (the format of ShapeNetVox32).

The array convention is binvox_rw's `read_as_3d_array(fix_coords=True)`, which Pix2Vox and
LegoFormer use to read ShapeNetVox32: the file stores voxels in x-z-y order (y fastest), and
the returned array is indexed [x, y, z]. Writing inverts exactly that, so a grid read from a
real ShapeNetVox32 file and written back gives the same bytes.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lego.base import atomic
from lego.base.errors import DataError


@dataclass
class BinvoxHeader:
    dims: tuple[int, int, int]
    translate: tuple[float, float, float] = (0.0, 0.0, 0.0)
    scale: float = 1.0


MAX_HEADER = 4096  # bytes: a binvox header is a few short lines


def _parse_header(raw: bytes, path: str) -> tuple[BinvoxHeader, int]:
    """(header, offset of the run-length data) of a binvox file's bytes (only its header need be there)."""
    header: dict[str, list[str]] = {}
    pos = 0
    number = 0
    while True:
        end = raw.find(b"\n", pos)
        if end < 0:
            raise DataError(f"{path}: truncated binvox header (no 'data' line)")
        line = raw[pos:end].decode("ascii", "replace").strip()
        pos = end + 1
        number += 1
        if number == 1:
            if not line.startswith("#binvox"):
                raise DataError(f"{path}: not a binvox file (first line {line[:20]!r}, expected '#binvox 1')")
            continue
        if line == "data":
            break
        if not line:
            raise DataError(f"{path}: blank line {number} in the binvox header; expected dim, translate and scale "
                            "lines, then 'data'")
        key, *values = line.split()
        header[key] = values
    try:
        dims = tuple(int(v) for v in header["dim"])
        translate = tuple(float(v) for v in header.get("translate", ["0", "0", "0"]))
        scale = float(header.get("scale", ["1"])[0])
    except (KeyError, ValueError, IndexError) as err:
        raise DataError(f"{path}: bad binvox header ({err!r}); expected dim, translate and scale lines") from None
    if len(dims) != 3:
        raise DataError(f"{path}: binvox 'dim' has {len(dims)} values, expected 3")
    if min(dims) < 1:
        raise DataError(f"{path}: binvox 'dim' is {' '.join(map(str, dims))}, expected three positive sizes")
    return BinvoxHeader(dims, translate, scale), pos


def _check_dims(header: BinvoxHeader, path: str, expected_dim: int | None) -> None:
    if expected_dim is not None and header.dims != (expected_dim,) * 3:
        raise DataError(f"{path}: binvox grid is {'x'.join(map(str, header.dims))}, expected {expected_dim}^3")


def _parse(raw: bytes, path: str, expected_dim: int | None = None) -> tuple[np.ndarray, BinvoxHeader]:
    header, pos = _parse_header(raw, path)
    _check_dims(header, path, expected_dim)  # from the header, before a grid of that size is decoded
    dims = header.dims
    rle = np.frombuffer(raw, dtype=np.uint8, offset=pos)
    if rle.size % 2:
        raise DataError(f"{path}: truncated binvox data (odd number of run-length bytes)")
    values, counts = rle[0::2], rle[1::2].astype(np.int64)
    n = int(np.prod(dims, dtype=np.int64))
    if counts.sum() != n:
        raise DataError(f"{path}: binvox data holds {counts.sum()} voxels, expected {n} for dim {dims}")
    flat = np.repeat(values.astype(bool), counts)
    grid = flat.reshape(dims).transpose(0, 2, 1)  # stored x-z-y -> [x, y, z]
    return np.ascontiguousarray(grid), header


def read_binvox(path: str | os.PathLike, expected_dim: int | None = None) -> np.ndarray:
    """Boolean grid (n, n, n) indexed as binvox_rw's read_as_3d_array; DataError on any problem."""
    grid, _ = read_binvox_with_header(path, expected_dim)
    return grid


def read_binvox_with_header(path: str | os.PathLike, expected_dim: int | None = None):
    path = str(path)
    try:
        raw = Path(path).read_bytes()
    except OSError as err:
        raise DataError(f"{path}: cannot read binvox ({err.strerror})") from None
    return _parse(raw, path, expected_dim)


def read_binvox_header(path: str | os.PathLike, expected_dim: int | None = None) -> BinvoxHeader:
    """The header of a binvox file, read without its data; DataError (naming the file) on any problem, and
    when `expected_dim` is given and the grid is not expected_dim^3."""
    path = str(path)
    try:
        with open(path, "rb") as f:
            raw = f.read(MAX_HEADER)
    except FileNotFoundError:
        raise DataError(f"{path}: binvox missing") from None
    except OSError as err:
        raise DataError(f"{path}: cannot read binvox ({err.strerror})") from None
    header, _ = _parse_header(raw, path)
    _check_dims(header, path, expected_dim)
    return header


def encode_binvox(grid: np.ndarray, translate=(0.0, 0.0, 0.0), scale: float = 1.0) -> bytes:
    """Bytes of a binvox file for a grid indexed [x, y, z] (the inverse of `read_binvox`)."""
    grid = np.asarray(grid, dtype=bool)
    if grid.ndim != 3:
        raise ValueError(f"grid: expected 3 dimensions, got shape {grid.shape}")
    flat = grid.transpose(0, 2, 1).reshape(-1).astype(np.uint8)  # [x, y, z] -> stored x-z-y
    # run-length encoding with runs of at most 255
    change = np.flatnonzero(np.diff(flat)) + 1
    starts = np.concatenate([[0], change])
    lengths = np.diff(np.concatenate([starts, [flat.size]]))
    out = bytearray()
    for value, length in zip(flat[starts], lengths):
        full, rest = divmod(int(length), 255)
        out += bytes([value, 255]) * full
        if rest:
            out += bytes([value, rest])
    d = grid.shape
    header = (f"#binvox 1\ndim {d[0]} {d[1]} {d[2]}\n"
              f"translate {translate[0]:g} {translate[1]:g} {translate[2]:g}\nscale {scale:g}\ndata\n")
    return header.encode("ascii") + bytes(out)


def write_binvox(path: str | os.PathLike, grid: np.ndarray, translate=(0.0, 0.0, 0.0), scale: float = 1.0) -> None:
    """Write atomically (a temporary file renamed into place)."""
    atomic.write_bytes(path, encode_binvox(grid, translate, scale))
