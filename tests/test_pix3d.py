"""The Pix3D reader on a fixture in the real Pix3D layout."""

import json

import pytest
import torch
from data_fixtures import make_pix3d_dataset

from lego.base.errors import DataError
from lego.data.pix3d import Pix3DDataset, downsample_voxels, segment_and_crop

BG = (240 / 255 - 0.5) / 0.5


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    return make_pix3d_dataset(tmp_path_factory.mktemp("pix3d"))


def test_items_follow_the_batch_contract(root):
    ds = Pix3DDataset(root, image_size=64)
    assert len(ds) == 3
    item = ds[0]
    assert item["images"].shape == (1, 3, 64, 64) and item["images"].dtype == torch.float32
    assert item["volume"].shape == (32, 32, 32) and set(item["volume"].unique().tolist()) == {0.0, 1.0}
    assert item["category"] == "chair" and item["taxonomy_id"] == "03001627"
    assert item["model_id"] == "IKEA_chair_a" and item["image"] == "img/chair/0001.jpg"
    batch = torch.utils.data.default_collate([ds[0], ds[1]])
    assert batch["images"].shape == (2, 1, 3, 64, 64) and batch["category"] == ["chair", "sofa"]


def test_mask_segments_and_bbox_crops(root):
    img = Pix3DDataset(root, image_size=64).image(0)  # (3, S, S) in [0, 1]
    # the crop is the bbox square: the object (red) spans the full width, background above/below
    centre = img[:, 32, 32]
    assert centre[0] > 0.8 and centre[1] < 0.2  # red object, jpeg tolerance
    top = img[:, :3]  # rows above the object inside the square: masked-out clutter -> constant 240
    torch.testing.assert_close(top, torch.full_like(top, 240 / 255), atol=1e-3, rtol=0)
    raw = Pix3DDataset(root, image_size=64, background=0).image(0)
    assert raw[:, :3].max() < 1e-3  # the background colour is the argument


def test_segment_and_crop_pads_with_background():
    import numpy as np

    image = np.zeros((10, 20, 3), np.uint8)
    mask = np.zeros((10, 20), np.uint8)
    mask[0:10, 15:20] = 255  # object touching the right edge
    image[mask > 0] = 255
    out = segment_and_crop(image, mask, [15, 0, 19, 9], 10, background=0)
    assert out.shape == (3, 10, 10)
    # square of side 10 centred on the bbox: columns 12..21 of the photo; 20, 21 lie outside -> padding
    assert out[:, :, 3:8].min() == 1 and out[:, :, :3].max() == 0 and out[:, :, 8:].max() == 0


def test_downsample_is_any_occupied():
    grid = torch.zeros(8, 8, 8, dtype=torch.bool)
    grid[0, 0, 0] = True
    out = downsample_voxels(grid, 2)
    assert out.shape == (2, 2, 2) and out[0, 0, 0] == 1 and out.sum() == 1


def test_full_voxels_and_filters(root):
    ds = Pix3DDataset(root, image_size=32, voxel_size=None, categories=["sofa"])
    assert len(ds) == 1 and ds[0]["volume"].shape == (128, 128, 128)
    assert ds[0]["taxonomy_id"] == "04256520"


def test_missing_and_broken_files_name_the_path(root, tmp_path):
    with pytest.raises(DataError, match="pix3d.json"):
        Pix3DDataset(tmp_path)
    entries = json.loads((root / "pix3d.json").read_text())
    entries[0]["mask"] = "mask/chair/9999.png"
    (tmp_path / "pix3d.json").write_text(json.dumps(entries))
    for sub in ("img", "model"):
        (tmp_path / sub).symlink_to(root / sub)
    with pytest.raises(DataError, match="9999.png"):
        Pix3DDataset(tmp_path)[0]
