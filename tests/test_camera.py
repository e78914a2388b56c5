"""The 3D-R2N2 camera convention (lego.data.camera): metadata text, geometry, voxel frame."""

import math

import numpy as np
import pytest

from lego.base.errors import DataError
from lego.data import camera
from lego.data.camera import View


def reference_extrinsic(azimuth, elevation, distance):
    """3D-R2N2's extrinsic as meshrcnn/PyTorch3D write it (Blender's z-up world, then the
    +90 deg x rotation Blender applies to .obj files): an independent formulation."""
    a, e = -math.radians(azimuth), -math.radians(elevation)
    sa, ca, se, ce = math.sin(a), math.cos(a), math.sin(e), math.cos(e)
    r_world2obj = np.array([[ca * ce, sa * ce, -se], [-sa, ca, 0], [ca * se, sa * se, ce]])
    r_obj2cam = np.array([[0.0, 1, 0], [0, 0, 1], [1, 0, 0]])
    blender = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])
    return r_obj2cam @ r_world2obj @ blender, -(r_obj2cam @ np.array([distance, 0, 0]))


def test_metadata_lines_use_the_real_number_format():
    views = [View(197.921409122, 26.0315051746, 0, 0.658486712062, 25), View(90.0, 25.5, 0, 0.7, 25)]
    text = camera.format_metadata(views)
    assert text == "197.921409122 26.0315051746 0 0.658486712062 25\n90 25.5 0 0.7 25\n"
    assert camera.parse_metadata(text) == views


@pytest.mark.parametrize("text,where", [("1 2 3 4\n", ":1:"), ("1 2 3 4 5\n1 2 x 4 5\n", ":2:")])
def test_bad_metadata_names_the_line(text, where):
    with pytest.raises(DataError, match=where):
        camera.parse_metadata(text, "meta.txt")


def test_missing_metadata_file_is_a_data_error(tmp_path):
    with pytest.raises(DataError, match="cannot read"):
        camera.read_metadata(tmp_path / "rendering_metadata.txt")


def test_sampled_cameras_lie_in_the_r2n2_ranges():
    views = camera.sample_views(np.random.default_rng(0), 500)
    az = np.array([v.azimuth for v in views])
    el = np.array([v.elevation for v in views])
    dr = np.array([v.distance_ratio for v in views])
    assert az.min() >= 0 and az.max() < 360 and np.ptp(az) > 300
    assert el.min() >= 25 and el.max() <= 30
    assert dr.min() >= 0.65 and dr.max() <= 0.95
    assert all(v.in_plane == 0 and v.fov == 25 for v in views)


@pytest.mark.parametrize("az,el,dr", [(0, 25, 0.65), (73.3, 27.1, 0.8), (211.6, 29.9, 0.95)])
def test_extrinsic_matches_meshrcnn_formulation(az, el, dr):
    R, t = camera.extrinsic(View(az, el, 0, dr))
    R_ref, t_ref = reference_extrinsic(az, el, dr * camera.MAX_CAMERA_DISTANCE)
    np.testing.assert_allclose(R, R_ref, atol=1e-12)
    np.testing.assert_allclose(t, t_ref, atol=1e-12)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)


def test_camera_geometry():
    v = View(0.0, 30.0, 0, 0.8)
    c = camera.camera_centre(v)
    assert np.linalg.norm(c) == pytest.approx(0.8 * 1.75)
    assert c[0] > 0 and c[1] > 0 and abs(c[2]) < 1e-12  # azimuth 0: in front (+x), above
    px, depth = camera.project(np.array([[0.0, 0, 0], [0, 0.2, 0], [0, 0, 0.2]]), v)
    np.testing.assert_allclose(px[0], [68.5, 68.5])  # the origin is at the image centre
    assert px[1, 1] < 68.5  # up is up in the image
    assert px[2, 0] < 68.5  # from the front, +z is on the image's left
    assert depth[0] == pytest.approx(0.8 * 1.75)
    # the focal length: a point at normalised image x = 1 sits on the right border
    R, t = camera.extrinsic(v)
    p = R.T @ (np.array([1.0 / camera.FOCAL, 0, -1.0]) * 2.0 - t)
    assert camera.project(p[None], v)[0][0, 0] == pytest.approx(137.0)


def test_voxel_frame_is_centred_cube_of_side_scale():
    w = camera.voxel_to_world(np.array([[0, 0, 0], [31, 31, 31]]), 32, 0.8)
    np.testing.assert_allclose(w[0], -w[1])
    np.testing.assert_allclose(w[1] - w[0], 0.8 * 31 / 32)


def test_silhouette_of_a_voxel_block_sits_where_projection_says():
    grid = np.zeros((32, 32, 32), bool)
    grid[12:20, 12:20, 12:20] = True  # a centred cube
    view = View(45.0, 27.0, 0, 0.8)
    mask = camera.silhouette(camera.voxel_shape_points(grid, 1.0), view)
    rows, cols = np.nonzero(mask)
    assert abs(rows.mean() - 68.5) < 2 and abs(cols.mean() - 68.5) < 2
    # shifted up by 8 voxels (a quarter of the cube): the silhouette moves up in the image
    up = camera.silhouette(camera.voxel_shape_points(np.roll(grid, 8, axis=1), 1.0), view)
    assert np.nonzero(up)[0].mean() < rows.mean() - 10
