"""`python -m lego data silhouette-check ROOT`: do the renderings and the voxels agree under the
3D-R2N2 camera convention?

For each object, its voxels (in world coordinates, `lego.data.camera.voxel_shape_points`) are
projected with the cameras of its rendering_metadata.txt, and the projected silhouette is
compared with each rendering's alpha mask (alpha > 0) by IoU. Prints one line per object and,
last, the overall mean over all views. On the real ShapeNet fixtures this gives ~0.9; a wrong
convention (e.g. azimuth off by 90 deg, or the metadata's 25 deg fov) gives well under 0.5.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lego.base.errors import DataError
from lego.data import camera, taxonomy
from lego.data.binvox import read_binvox_with_header


def view_ious(grid: np.ndarray, scale: float, views: list[camera.View], alphas: list[np.ndarray]) -> list[float]:
    """IoU per view between the projected voxels of grid (n, n, n) and the masks alphas
    [(h, w) bool]."""
    points = camera.voxel_shape_points(grid, scale)
    out = []
    for view, mask in zip(views, alphas):
        sil = camera.silhouette(points, view, mask.shape[0])
        union = np.logical_or(sil, mask).sum()
        out.append(float(np.logical_and(sil, mask).sum() / union) if union else 1.0)
    return out


def _alpha(path: Path) -> np.ndarray:
    from PIL import Image

    try:
        with Image.open(path) as im:
            if im.mode != "RGBA":
                raise DataError(f"{path}: image mode {im.mode}, expected RGBA (the mask is the alpha channel)")
            return np.asarray(im)[..., 3] > 0
    except OSError as err:
        raise DataError(f"{path}: cannot read rendering ({err})") from None


def find_objects(root: Path) -> list[tuple[str, str]]:
    """(taxonomy_id, model_id) of every object with a voxel folder under root, sorted."""
    vox_root = root / taxonomy.VOXEL_TEMPLATE.split("/")[0]
    ren_root = root / taxonomy.RENDERING_TEMPLATE.split("/")[0]
    if not vox_root.is_dir() or not ren_root.is_dir():
        raise DataError(f"{root}: not a dataset in the 3D-R2N2 layout "
                        f"(expected folders {ren_root.name}/ and {vox_root.name}/)")
    objects = sorted((p.parent.parent.name, p.parent.name) for p in vox_root.glob("*/*/model.binvox"))
    if not objects:
        raise DataError(f"{vox_root}: no <taxonomy_id>/<model_id>/model.binvox files")
    return objects


def check_object(root: Path, taxonomy_id: str, model_id: str) -> list[float]:
    ids = {"taxonomy_id": taxonomy_id, "model_id": model_id}
    vox = root / taxonomy.VOXEL_TEMPLATE.format(**ids)
    meta = root / taxonomy.METADATA_TEMPLATE.format(**ids)
    if not meta.is_file():
        raise DataError(f"{meta}: missing camera metadata for {taxonomy_id}/{model_id}")
    grid, header = read_binvox_with_header(vox)
    views = camera.read_metadata(meta)
    if not views:
        raise DataError(f"{meta}: no camera lines")
    alphas = [_alpha(root / taxonomy.RENDERING_TEMPLATE.format(view=i, **ids)) for i in range(len(views))]
    return view_ious(grid, header.scale, views, alphas)


def run(args) -> int:
    root = Path(args.root)
    if not root.is_dir():
        raise DataError(f"{root}: no such dataset folder")
    all_ious = []
    for tid, mid in find_objects(root):
        ious = check_object(root, tid, mid)
        all_ious += ious
        print(f"{tid}/{mid}: IoU {np.mean(ious):.3f} (min {min(ious):.3f}, {len(ious)} views)")
    print(f"mean IoU {np.mean(all_ious):.3f} over {len(all_ious)} views")
    return 0
