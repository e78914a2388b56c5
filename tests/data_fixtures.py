"""Tiny datasets in the exact on-disk layouts, built by tests (committed tests never read ../shared).

    from data_fixtures import make_r2n2_dataset, make_pix3d_dataset
    root = make_r2n2_dataset(tmp_path / "r2n2")          # 3 categories x (2 train, 1 val, 1 test)

3D-R2N2 layout: ShapeNet.json (Pix2Vox style), ShapeNetRendering/<tid>/<mid>/rendering/{00..23.png,
rendering_metadata.txt, renderings.txt}, ShapeNetVox32/<tid>/<mid>/model.binvox. Every object is
a random box; each rendering is a 137x137 RGBA PNG with a transparent background, an opaque
rectangle and a one-pixel half-transparent rim. The red channel of the rectangle encodes the view
index (R = 10 * view + 5), so tests can tell which view they got. 12 objects take ~0.15 s.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
from PIL import Image

from lego.data.binvox import encode_binvox
from lego.data.taxonomy import CATEGORIES

DEFAULT_CATEGORIES = ("03001627", "02691156", "04379243")  # chair, airplane, table


def view_red(view: int) -> int:
    """The red value of the rectangle in view `view` of a fixture object."""
    return 10 * view + 5


def model_id(taxonomy_id: str, split: str, i: int, seed: int = 0) -> str:
    return hashlib.md5(f"{seed}/{taxonomy_id}/{split}/{i}".encode()).hexdigest()


def _rendering(rng: np.random.Generator, view: int, size: int) -> np.ndarray:
    img = np.zeros((size, size, 4), np.uint8)  # transparent black, like the R2N2 renderings
    y0, x0 = rng.integers(20, 50, 2)
    y1, x1 = rng.integers(90, 120, 2)
    img[y0 - 1:y1 + 1, x0 - 1:x1 + 1] = (view_red(view), 120, 200, 128)  # half-transparent rim
    img[y0:y1, x0:x1] = (view_red(view), rng.integers(0, 256), rng.integers(0, 256), 255)
    return img


def box(lo, hi, n: int = 32) -> np.ndarray:
    """An (n, n, n) boolean grid, True on the box [lo, hi) (per axis)."""
    grid = np.zeros((n, n, n), bool)
    grid[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]] = True
    return grid


def _box_grid(rng: np.random.Generator, n: int = 32) -> np.ndarray:
    return box(rng.integers(2, 12, 3), rng.integers(18, 30, 3), n)


def write_object(root: Path, taxonomy_id: str, mid: str, rng: np.random.Generator, *, n_views: int = 24,
                 size: int = 137) -> None:
    rdir = root / "ShapeNetRendering" / taxonomy_id / mid / "rendering"
    rdir.mkdir(parents=True)
    meta = []
    for v in range(n_views):
        Image.fromarray(_rendering(rng, v, size), "RGBA").save(rdir / f"{v:02d}.png", compress_level=1)
        az, el, dist = rng.uniform(0, 360), rng.uniform(25, 30), rng.uniform(0.65, 0.95)
        meta.append(f"{az} {el} 0 {dist} 25")
    (rdir / "rendering_metadata.txt").write_text("\n".join(meta) + "\n")
    (rdir / "renderings.txt").write_text("".join(f"{v:02d}.png\n" for v in range(n_views)))
    vdir = root / "ShapeNetVox32" / taxonomy_id / mid
    vdir.mkdir(parents=True)
    (vdir / "model.binvox").write_bytes(encode_binvox(_box_grid(rng), (-0.5, -0.5, -0.5), 1.0))


def make_r2n2_dataset(root, *, categories=DEFAULT_CATEGORIES, n_train: int = 2, n_val: int = 1, n_test: int = 1,
                      n_views: int = 24, size: int = 137, seed: int = 0) -> Path:
    """Build a dataset in the 3D-R2N2 layout under `root`; returns root as a Path.

    categories: taxonomy ids (default chair, airplane, table); n_train/n_val/n_test objects per
    category and split; model ids are md5 hex strings like the real ones (see `model_id`).
    """
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    taxonomy = []
    for tid in categories:
        entry = {"taxonomy_id": tid, "taxonomy_name": CATEGORIES.get(tid, tid), "baseline": {},
                 "train": [], "val": [], "test": []}
        for split, count in (("train", n_train), ("val", n_val), ("test", n_test)):
            for i in range(count):
                mid = model_id(tid, split, i, seed)
                write_object(root, tid, mid, rng, n_views=n_views, size=size)
                entry[split].append(mid)
        taxonomy.append(entry)
    (root / "ShapeNet.json").write_text(json.dumps(taxonomy, indent=2))
    return root


# -------------------------------------------------------------------- Pix3D
PIX3D_DEFAULT = (("chair", "IKEA_chair_a"), ("sofa", "IKEA_sofa_b"), ("table", "IKEA_table_c"))


def make_pix3d_dataset(root, *, items=PIX3D_DEFAULT, voxel_dim: int = 128, seed: int = 0) -> Path:
    """Build a Pix3D-layout dataset: pix3d.json, img/<cat>/NNNN.jpg, mask/<cat>/NNNN.png,
    model/<cat>/<model>/voxel.mat (key 'voxel', voxel_dim^3 uint8). One image per item.

    Each image is a non-square photo with a red object rectangle on a noisy green background;
    the mask marks the rectangle; bbox is the rectangle's [x0, y0, x1, y1] (inclusive pixels).
    """
    import scipy.io

    root = Path(root)
    rng = np.random.default_rng(seed)
    entries = []
    for k, (cat, model) in enumerate(items):
        w, h = 160 + 20 * k, 120
        img = np.zeros((h, w, 3), np.uint8)
        img[..., 1] = rng.integers(100, 200, (h, w))  # cluttered green background
        x0, y0, x1, y1 = 30 + 5 * k, 20, 110 + 5 * k, 90
        img[y0:y1 + 1, x0:x1 + 1] = (220, 30, 30)
        mask = np.zeros((h, w), np.uint8)
        mask[y0:y1 + 1, x0:x1 + 1] = 255
        name = f"{k + 1:04d}"
        for sub, arr, ext in (("img", img, "jpg"), ("mask", mask, "png")):
            (root / sub / cat).mkdir(parents=True, exist_ok=True)
            Image.fromarray(arr).save(root / sub / cat / f"{name}.{ext}", quality=95)
        vdir = root / "model" / cat / model
        vdir.mkdir(parents=True, exist_ok=True)
        vox = np.zeros((voxel_dim,) * 3, np.uint8)
        q = voxel_dim // 4
        vox[q:3 * q, q:2 * q, q:3 * q] = 1
        scipy.io.savemat(vdir / "voxel.mat", {"voxel": vox}, do_compression=True)
        entries.append({
            "img": f"img/{cat}/{name}.jpg", "category": cat, "img_size": [w, h],
            "2d_keypoints": [], "mask": f"mask/{cat}/{name}.png", "img_source": "self",
            "model": f"model/{cat}/{model}/model.obj", "model_raw": f"model/{cat}/{model}/model.obj",
            "model_source": "IKEA", "3d_keypoints": f"model/{cat}/{model}/3d_keypoints.txt",
            "voxel": f"model/{cat}/{model}/voxel.mat", "rot_mat": np.eye(3).tolist(),
            "trans_mat": [0.0, 0.0, 2.5], "focal_length": 35.0, "cam_position": [0.0, 0.0, 2.5],
            "inplane_rotation": 0.0, "truncated": False, "occluded": False, "slightly_occluded": False,
            "bbox": [x0, y0, x1, y1],
        })
    (root / "pix3d.json").write_text(json.dumps(entries))
    return root


def write_fake_ablation_notebook(folder, code: str, ablation: str = "weight_sharing") -> Path:
    """A stand-in ablation notebook for sweep tests: the ablation's parameters cell, then `code`."""
    import nbformat
    from nbformat.v4 import new_code_cell, new_notebook

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    params = ('PRESET = "tiny"\nDATA_DIR = ""\nSEED = 0\nEVAL_VIEWS = "1"\nMAX_STEPS = -1\nSHARE_LAYERS = False\n'
              'RUN_DIR = ""\nMODEL_CACHE = ""')
    nb = new_notebook(cells=[new_code_cell(params, metadata={"tags": ["parameters"]}), new_code_cell(code)])
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    nbformat.write(nb, folder / f"{ablation}.ipynb")
    return folder
