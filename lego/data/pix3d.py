"""Pix3D (real photos with masks and voxelised models), read the way the paper uses it.

    root/pix3d.json                        list of entries: "img", "mask", "voxel", "category", "bbox", ...
    root/img/<category>/NNNN.jpg|png       photos
    root/mask/<category>/NNNN.png          object masks (0 / 255)
    root/model/<category>/<model>/voxel.mat  key "voxel": 128^3 occupancy

As in §4.4 of the paper, the object is segmented with its ground-truth mask and put on a constant
background (240, the test background of the ShapeNet pipeline). The image is cropped to a square
around the bbox (as Pix2Vox's CenterCrop with a bounding box, padded with the background where
the square leaves the photo), resized to the model's input and normalised like ShapeNet.
The voxel grid is max-pooled to `voxel_size` (a cell is occupied if any of its voxels is).
Note: the axis convention of Pix3D's voxel.mat is not aligned to ShapeNetVox32 here; compare
shapes visually, not voxel-by-voxel, unless you know the alignment.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Iterable

import numpy as np
import torch
import torch.nn.functional as F
from PIL import Image

from lego.base.errors import DataError, UsageError
from lego.data import transforms as T
from lego.data.layout import read_json_list
from lego.data.taxonomy import NAME_TO_ID


def _read_image(path: Path, mode: str) -> np.ndarray:
    try:
        with Image.open(path) as im:
            return np.asarray(im.convert(mode))
    except FileNotFoundError:
        raise DataError(f"{path}: Pix3D file missing") from None
    except (OSError, ValueError, SyntaxError) as err:
        raise DataError(f"{path}: unreadable image ({err})") from None


def read_voxel_mat(path: str | os.PathLike, key: str = "voxel") -> np.ndarray:
    """Boolean (n, n, n) grid from a Pix3D voxel.mat; DataError names the file."""
    import scipy.io

    try:
        data = scipy.io.loadmat(str(path))
    except FileNotFoundError:
        raise DataError(f"{path}: voxel file missing") from None
    except (OSError, ValueError, TypeError) as err:
        raise DataError(f"{path}: unreadable .mat ({err})") from None
    if key not in data:
        raise DataError(f"{path}: no {key!r} array in the .mat (keys: {', '.join(k for k in data if not k.startswith('__'))})")
    grid = np.asarray(data[key])
    if grid.ndim != 3 or len(set(grid.shape)) != 1:
        raise DataError(f"{path}: voxel array has shape {grid.shape}, expected a cube (n, n, n)")
    return grid > 0


def downsample_voxels(grid: torch.Tensor, size: int) -> torch.Tensor:
    """bool/float (n, n, n) -> float (size, size, size) in {0, 1}: occupied if any voxel of the block is."""
    n = grid.shape[0]
    if n % size:
        raise UsageError(f"voxel grid of side {n} cannot be pooled to {size} (expected a divisor)")
    if n == size:
        return grid.float()
    return F.max_pool3d(grid.float()[None, None], n // size)[0, 0]


def segment_and_crop(image: np.ndarray, mask: np.ndarray, bbox, image_size: int, *,
                     background: int = T.TEST_BACKGROUND, margin: float = 0.0) -> torch.Tensor:
    """uint8 (H, W, 3) photo + (H, W) mask + bbox [x0, y0, x1, y1] -> float (3, S, S) in [0, 1].

    Pixels outside the mask take `background`; the crop is the square of side
    max(bbox w, bbox h) * (1 + margin) centred on the bbox, padded with the background.
    """
    x = torch.from_numpy(image.copy()).permute(2, 0, 1).float() / 255.0  # (3, H, W)
    inside = torch.from_numpy(mask > 127)[None]
    x = torch.where(inside, x, torch.full_like(x, background / 255.0))
    x0, y0, x1, y1 = (float(v) for v in bbox)
    side = max(x1 - x0 + 1, y1 - y0 + 1) * (1 + margin)
    cx, cy = (x0 + x1 + 1) / 2, (y0 + y1 + 1) / 2
    left, top = int(round(cx - side / 2)), int(round(cy - side / 2))
    side = max(1, int(round(side)))
    h, w = x.shape[1:]
    canvas = torch.full((3, side, side), background / 255.0)
    sx0, sy0 = max(left, 0), max(top, 0)
    sx1, sy1 = min(left + side, w), min(top + side, h)
    if sx1 > sx0 and sy1 > sy0:
        canvas[:, sy0 - top:sy1 - top, sx0 - left:sx1 - left] = x[:, sy0:sy1, sx0:sx1]
    out = F.interpolate(canvas[None], size=(image_size, image_size), mode="bilinear", antialias=True,
                        align_corners=False)[0]
    return out.clamp(0, 1)


class Pix3DDataset(torch.utils.data.Dataset):
    """Pix3D photos as single-view model inputs.

    Items: {"images": float32 (1, 3, S, S) normalised like ShapeNet, "volume": float32
    (voxel_size,)*3 in {0, 1} (Pix3D's own 128^3 grid with voxel_size=None),
    "taxonomy_id": the R2N2 id of the category or "" (bed, desk, ...), "model_id": the model
    folder, "category": Pix3D's name, "image": the photo path relative to root}.

    Args:
        root: Pix3D root; json_file: the annotation file inside it.
        image_size: side S of the model input; background: constant colour (uint8) behind the object.
        categories: keep only these Pix3D categories; skip_occluded / skip_truncated: drop those.
        voxel_size: side to pool the voxels to (32 = ShapeNetVox32), None for Pix3D's own 128.
        margin: extra fraction of the bbox side kept around the object.
    """

    def __init__(self, root: str | os.PathLike, *, image_size: int = 224, categories: Iterable[str] | None = None,
                 background: int = T.TEST_BACKGROUND, voxel_size: int | None = 32, json_file: str = "pix3d.json",
                 skip_occluded: bool = False, skip_truncated: bool = False, margin: float = 0.0):
        self.root = Path(root)
        path = self.root / json_file
        entries = read_json_list(path, "Pix3D annotation", "Pix3D's pix3d.json")
        wanted = set(categories) if categories is not None else None
        self.entries = []
        for i, e in enumerate(entries):
            missing = [k for k in ("img", "mask", "voxel", "category", "bbox") if k not in e]
            if missing:
                raise DataError(f"{path}: entry {i} lacks {', '.join(missing)}")
            if wanted is not None and e["category"] not in wanted:
                continue
            if (skip_occluded and e.get("occluded")) or (skip_truncated and e.get("truncated")):
                continue
            self.entries.append(e)
        self.image_size, self.background, self.voxel_size, self.margin = image_size, background, voxel_size, margin

    def __len__(self) -> int:
        return len(self.entries)

    def image(self, index: int) -> torch.Tensor:
        """float (3, S, S) in [0, 1]: the segmented, cropped photo (before normalisation)."""
        e = self.entries[index]
        img = _read_image(self.root / e["img"], "RGB")
        mask = _read_image(self.root / e["mask"], "L")
        if mask.shape != img.shape[:2]:
            raise DataError(f"{self.root / e['mask']}: mask is {mask.shape[1]}x{mask.shape[0]}, "
                            f"image {e['img']} is {img.shape[1]}x{img.shape[0]}")
        return segment_and_crop(img, mask, e["bbox"], self.image_size, background=self.background,
                                margin=self.margin)

    def volume(self, index: int) -> torch.Tensor:
        grid = torch.from_numpy(read_voxel_mat(self.root / self.entries[index]["voxel"]))
        return downsample_voxels(grid, self.voxel_size) if self.voxel_size else grid.float()

    def __getitem__(self, index: int) -> dict:
        if not 0 <= index < len(self):
            raise IndexError(index)
        e = self.entries[index]
        return {
            "images": T.normalise(self.image(index))[None].float(),  # (1, 3, S, S)
            "volume": self.volume(index),
            "taxonomy_id": NAME_TO_ID.get(e["category"], ""),
            "model_id": Path(e["voxel"]).parent.name,
            "category": e["category"],
            "image": e["img"],
        }
